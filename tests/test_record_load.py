"""``dct-hil record`` at full HS-CAN load: nothing lost, nothing reordered, a complete file after
the signal (CI-sized: 5 s at 4000 frames/s; ``python bench/record.py`` runs it for minutes).

- udp_multicast inside a private network namespace (tests/test_realtime.py's ``needs_netns``):
  ``dct-hil replay`` plays 20000 frames with a 32-bit sequence number in their payload, two
  ``dct-hil record`` subprocesses record them side by side (``.blf`` then SIGTERM, ``.log`` then
  SIGINT) and are both stalled for 0.5 s in the middle (SIGSTOP/SIGCONT: what a loaded machine
  does to them; the socket's receive buffer must hold the 2000 frames meanwhile), the files are
  read back with hil.logs.io.read_frames; and a recorder stopped while 1 s behind the bus writes the
  frames queued for it before it closes the file;
- SocketCAN ``vcan0`` with can-utils as the independent peer (marked ``socketcan``, skipped
  without vcan0 like tests/test_socketcan.py; run it with ``../shared/tools/vcan-run python -m
  pytest tests/test_record_load.py -m socketcan``): ``cangen`` sends 20000 frames with an
  incrementing payload every 0.25 ms, ``dct-hil record`` records them into ``.blf`` (stalled for
  0.5 s too) and gets SIGINT, and ``candump -L``'s own log of the same traffic must agree with ours.

4000 frames/s of 8-byte frames is 108 % of 500 kbit/s by the recorder's bus-load estimate (worst-case
stuffing, 135 bit/frame): full load and a little more, which a virtual bus permits.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.rig.buses import DEFAULT_UDP_GROUP, netns_argv
from hil.logs.io import read_frames
from test_realtime import needs_netns           # the same skip logic as the other udp_multicast tests
from bg_process import Bg
from test_socketcan import REASON as SOCKETCAN_SKIP, rt_env

pytestmark = pytest.mark.realtime     # the wall clock: never beside another test under xdist

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
RATE = 4000.0
N = 20000                          # 5 s at 4000 frames/s
FRAME_ID = 0x123
XOR = 0xA5A5A5A5


def write_sequence_log(path: Path, n: int, rate: float) -> None:
    """candump -L log: ``n`` frames at ``rate``; bytes 0-3 the sequence number, 4-7 it XOR 0xA5A5A5A5."""
    with open(path, "w") as f:
        for k in range(n):
            f.write(f"({k / rate:.6f}) vcan0 {FRAME_ID:03X}#{struct.pack('<II', k, k ^ XOR).hex().upper()} R\n")


def sequence(frames) -> np.ndarray:
    """Bytes 0-3 of every frame as a little-endian 32-bit number (int64)."""
    return np.ascontiguousarray(frames.data[:, :4]).view("<u4").ravel().astype(np.int64)


def loss_report(seq: np.ndarray, n: int) -> str:
    uniq = np.unique(seq)
    lost = np.setdiff1d(np.arange(n), uniq)
    return (f"{len(seq)} of {n} recorded, {len(lost)} lost (first {lost[:10].tolist()}), "
            f"{len(seq) - len(uniq)} duplicated, {int(np.count_nonzero(np.diff(seq) < 0))} out of order")


#: a loaded machine stalls a process now and then (bench/record.py saw 300 ms); the test stalls both
#: recorders for this long (SIGSTOP, SIGCONT) in the middle of the traffic: 2000 frames arrive
#: meanwhile, ~1.7 MB in the kernel's accounting, 8 times the default receive buffer (208 KiB)
STALL_S = 0.5
STALL_BYTES = int(STALL_S * RATE * 850)


def _buffer_note() -> str | None:
    """None where a socket here can get a receive buffer that holds the stall (as the recorder asks:
    SO_RCVBUFFORCE, else SO_RCVBUF up to net.core.rmem_max), else why not."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, 16 * 1024 * 1024)
                break
            except OSError:
                continue
        got = s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    if got >= 2 * STALL_BYTES:
        return None
    return (f"no socket here gets a receive buffer that holds a {STALL_S} s stall ({got // 1024} KiB: no "
            "CAP_NET_ADMIN and a small net.core.rmem_max): recorded without the stall")


BUFFER_NOTE = _buffer_note()

#: runs inside the namespace: two recorders, replay as the sender, a stall, then the signals; JSON out
DRIVER = r"""
import json, os, signal, subprocess, sys, time
py, group, src, tmp, stall_s = sys.argv[1:6]
stall_s = float(stall_s)
plan = [("blf", signal.SIGTERM), ("log", signal.SIGINT)]

def text(name):
    return open(f"{tmp}/{name}.err").read()

def wait_for(proc, name, needle, timeout):
    end = time.monotonic() + timeout
    while needle not in text(name):
        if proc.poll() is not None or time.monotonic() > end:
            sys.exit(f"{name}: no {needle!r}: " + text(name))
        time.sleep(0.02)

def drops(pid):
    # kernel drops (full receive buffer) of the UDP sockets of pid, from /proc/net/udp
    links = [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")]
    inodes = {l[8:-1] for l in links if l.startswith("socket:[")}
    return sum(int(l.split()[-1]) for l in open("/proc/net/udp").readlines()[1:] if l.split()[9] in inodes)

def start(name, argv):
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=open(f"{tmp}/{name}.err", "w"))

recs = {fmt: start(f"record-{fmt}", [py, "-m", "hil", "record", "-i", "udp_multicast", "-c", group,
                                     "-o", f"{tmp}/rec.{fmt}", "-q"]) for fmt, _ in plan}
for fmt, p in recs.items():
    wait_for(p, f"record-{fmt}", "record: recording", 60)
time.sleep(0.3)
rep = start("replay", [py, "-m", "hil", "replay", src, "-i", "udp_multicast", "-c", group, "-q"])
wait_for(rep, "replay", "frames over", 60)           # printed just before the first frame
stalled = None
if stall_s > 0:
    time.sleep(2.0)
    for p in recs.values():
        p.send_signal(signal.SIGSTOP)
    t = time.monotonic()
    time.sleep(stall_s)
    for p in recs.values():
        p.send_signal(signal.SIGCONT)
    stalled = [round(time.monotonic() - t, 3), rep.poll() is None]      # ... while the replay still ran
rc = rep.wait(120)
time.sleep(1.0)
out = {"replay_rc": rc, "replay_err": text("replay"), "load": os.getloadavg()[0], "stalled": stalled}
for fmt, sig in plan:
    out[fmt] = {"drops": drops(recs[fmt].pid)}
    recs[fmt].send_signal(sig)
for fmt, sig in plan:
    try:
        rc = recs[fmt].wait(60)
    except subprocess.TimeoutExpired:
        recs[fmt].kill()
        rc = "killed: no stop within 60 s after " + signal.Signals(sig).name
    out[fmt].update(rc=rc, sig=signal.Signals(sig).name, err=text(f"record-{fmt}"))
print(json.dumps(out))
"""


@needs_netns
def test_record_udp_multicast_4000_frames_per_s_loses_nothing_and_stops_cleanly(tmp_path):
    """... also across a 0.5 s stall of both recorders, which their receive buffer must hold (16 MiB
    with CAP_NET_ADMIN, else up to net.core.rmem_max; without the stall where neither is enough)."""
    src = tmp_path / "sequence.log"
    write_sequence_log(src, N, RATE)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    r = subprocess.run(netns_argv([PY, "-c", DRIVER, PY, DEFAULT_UDP_GROUP, str(src), str(tmp_path),
                                   str(0.0 if BUFFER_NOTE else STALL_S)]),
                       capture_output=True, text=True, timeout=240, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["replay_rc"] == 0 and f"{N} frames sent" in res["replay_err"], res["replay_err"]
    print("\n" + res["replay_err"].strip().splitlines()[-1])
    if BUFFER_NOTE:
        print(BUFFER_NOTE)
    else:
        assert res["stalled"][1], "the replay ended before the stall: the stall tested nothing"
        print(f"both recorders stalled for {res['stalled'][0]} s in the middle of the traffic")
    for fmt, sig in (("blf", "SIGTERM"), ("log", "SIGINT")):
        rec = res[fmt]
        assert rec["rc"] == 0 and f"stopped by {sig}" in rec["err"] and "Traceback" not in rec["err"], rec
        fr = read_frames(tmp_path / f"rec.{fmt}")
        assert not fr.problems, fr.problems[:3]          # complete: for BLF the header's size matches the file
        seq = sequence(fr)
        detail = (f".{fmt}: {loss_report(seq, N)}; kernel socket drops {rec['drops']}, load {res['load']:.1f}; "
                  f"{rec['err'].splitlines()[0]}")
        assert rec["drops"] == 0, detail
        assert np.array_equal(seq, np.arange(N)), detail
        assert f"record: {N} frames in" in rec["err"], rec["err"]
        assert np.all(fr.can_id == FRAME_ID) and np.all(fr.length == 8), detail
        chk = np.ascontiguousarray(fr.data[:, 4:8]).view("<u4").ravel()
        assert np.array_equal(chk, (np.arange(N, dtype=np.uint32) ^ np.uint32(XOR))), detail
        print(f".{fmt}: {N} frames recorded in order, stopped by {sig}; {rec['err'].strip().splitlines()[-1]}")


#: inside the namespace: the recorder is stalled, then stopped while 1 s of traffic is queued for it
BEHIND_DRIVER = r"""
import json, signal, struct, subprocess, sys, time
import can
py, group, out, tmp, rate = sys.argv[1:6]
rate = float(rate)
err = open(f"{tmp}/record.err", "w")
rec = subprocess.Popen([py, "-m", "hil", "record", "-i", "udp_multicast", "-c", group, "-o", out, "-q"],
                       stdin=subprocess.DEVNULL, stderr=err)
end = time.monotonic() + 60
while "record: recording" not in open(f"{tmp}/record.err").read():
    if rec.poll() is not None or time.monotonic() > end:
        sys.exit("recorder did not start: " + open(f"{tmp}/record.err").read())
    time.sleep(0.02)
time.sleep(0.3)
bus = can.Bus(interface="udp_multicast", channel=group, fd=False)
n, stop_at, k_sig = int(2.5 * rate), int(2 * rate), None
t0 = time.perf_counter()
for k in range(n):
    while time.perf_counter() < t0 + k / rate:
        pass
    bus.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=struct.pack("<II", k, k ^ 0xA5A5A5A5)))
    if k + 1 == int(rate):
        rec.send_signal(signal.SIGSTOP)            # 1 s of frames queue up in its socket ...
    if k + 1 == stop_at:
        rec.send_signal(signal.SIGCONT)            # ... and it is told to stop at once
        rec.send_signal(signal.SIGTERM)
        k_sig = k + 1
bus.shutdown()
try:
    rc = rec.wait(60)
except subprocess.TimeoutExpired:
    rec.kill()
    rc = "killed: no stop within 60 s"
print(json.dumps({"rc": rc, "k_sig": k_sig, "n": n, "err": open(f"{tmp}/record.err").read()}))
"""


@needs_netns
@pytest.mark.skipif(BUFFER_NOTE is not None, reason=BUFFER_NOTE or "")
def test_record_stopped_while_behind_writes_what_was_queued(tmp_path):
    """SIGTERM to a recorder 1 s behind the bus: the 4000 frames the kernel holds for it, received
    before the signal, are written before the file is closed (they used to be dropped)."""
    out = tmp_path / "behind.blf"
    r = subprocess.run(netns_argv([PY, "-c", BEHIND_DRIVER, PY, DEFAULT_UDP_GROUP, str(out), str(tmp_path),
                                   str(RATE)]),
                       capture_output=True, text=True, timeout=240, cwd=ROOT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["rc"] == 0 and "stopped by SIGTERM" in res["err"] and "Traceback" not in res["err"], res
    assert "warning" not in res["err"], res["err"]
    fr = read_frames(out)
    assert not fr.problems, fr.problems[:3]
    seq = sequence(fr)
    k = res["k_sig"]
    # every frame sent before the signal, in order; perhaps some sent while it caught up, never a gap
    assert len(seq) >= k and np.array_equal(seq, np.arange(len(seq))), loss_report(seq[:k], k)
    print(f"\nstopped 1 s behind: {k} frames sent before SIGTERM, {len(seq)} written; "
          f"{res['err'].strip().splitlines()[-1]}")


# ---- SocketCAN ----------------------------------------------------------------------------------
IFACE = "vcan0"


def _in_uml() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return "User Mode Linux" in f.read()
    except OSError:
        return False


#: cangen's gap: 0.25 ms, 4000 frames/s where the kernel keeps such a timer. User-mode Linux
#: (shared/tools/vcan-run) stretches every sleep (0.25 ms takes 0.5 ms and more: 1700-2300 frames/s
#: with one frame per gap), so there three frames go per gap: 3000-4100 frames/s measured on this
#: shared machine
BURST = 3 if _in_uml() else 1
CANGEN = ["cangen", IFACE, "-g", "0.25", "-c", str(BURST), "-I", "i", "-L", "8", "-D", "i", "-n", str(N),
          "-p", "100"]
#: candump's receive buffer (-r) as large as ours: the reference must not drop frames either
CANDUMP = ["candump", "-L", "-r", str(16 * 1024 * 1024), IFACE]


def _socketcan_reason() -> str | None:
    if SOCKETCAN_SKIP:
        return SOCKETCAN_SKIP.replace("tests/test_socketcan.py", "tests/test_record_load.py")
    if shutil.which("cangen") is None:
        return "can-utils' cangen not installed: apt-get install can-utils"
    return None


SC_REASON = _socketcan_reason()


@pytest.mark.socketcan
@pytest.mark.skipif(SC_REASON is not None, reason=SC_REASON or "")
def test_record_vcan0_cangen_4000_frames_per_s_agrees_with_candump(tmp_path):
    """cangen sends 20000 frames, ``dct-hil record`` records them into .blf (and is stalled for
    0.5 s in the middle, as a loaded machine does), SIGINT: all frames in order, as candump saw them."""
    out = tmp_path / "x.blf"
    cd_path = tmp_path / "candump.log"
    stalled = None
    with open(cd_path, "w") as cd_out:
        dump = Bg(CANDUMP, tmp_path, "candump", stdout=cd_out, env=rt_env())
        rec = Bg([PY, "-m", "hil", "record", "-i", "socketcan", "-c", IFACE, "-o", out], tmp_path, "record",
                 env=rt_env())
        try:
            rec.wait_for(r"record: recording", 120)
            time.sleep(0.5)
            t = time.monotonic()
            gen = subprocess.Popen(CANGEN, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                   text=True)
            time.sleep(2.0)
            rec.proc.send_signal(signal.SIGSTOP)
            time.sleep(STALL_S)
            rec.proc.send_signal(signal.SIGCONT)
            stalled = gen.poll() is None                 # ... while cangen still sent
            _, gen_err = gen.communicate(timeout=600)
            send_s = time.monotonic() - t
            assert gen.returncode == 0, gen_err
            time.sleep(1.0)
        finally:
            rec.proc.send_signal(signal.SIGCONT)
            rc = rec.stop(signal.SIGINT, timeout=60)
            dump.stop(signal.SIGINT)
    err = rec.text()
    assert rc == 0 and "stopped by SIGINT" in err and "Traceback" not in err, err
    assert stalled, "cangen was done before the stall: the stall tested nothing"
    ours, theirs = read_frames(out), read_frames(cd_path)
    assert not ours.problems and not theirs.problems, (ours.problems[:3], theirs.problems[:3])
    seq = sequence(ours)
    detail = f"ours: {loss_report(seq, N)}; candump: {len(theirs)} frames; cangen took {send_s:.1f} s; {err}"
    if len(seq) < N and "still behind the bus" in err:
        # a guest that writes slower than cangen sends: after the stop the recorder catches up for
        # hil.logs.record.CATCH_UP_S and then says it cut the rest. What it wrote must be every frame
        # up to there, in order, and its count must say so; the 4000 frames/s claim is untested
        assert np.array_equal(seq, np.arange(len(seq))), detail
        assert f"record: {len(seq)} frames in" in err, err
        pytest.skip(f"this machine's recorder fell behind cangen's {RATE:g} frames/s: {len(seq)} of {N} "
                    f"written before its catch-up limit (a gap-free prefix, and it warned); the no-loss "
                    f"claim at this rate was not tested here. {err.strip().splitlines()[-2]}")
    # cangen -D i: the payload is a 64-bit little-endian counter from 0; -I i: the id counts up, 11 bits
    assert np.array_equal(seq, np.arange(N)), detail
    assert np.all(ours.data[:, 4:8] == 0) and np.all(ours.length == 8), detail
    assert np.array_equal(ours.can_id, np.arange(N) % 0x800), detail
    assert f"record: {N} frames in" in err, err
    # candump's own log of the same traffic: the same frames in the same order, the same times
    assert len(theirs) == N, detail
    assert np.array_equal(ours.can_id, theirs.can_id) and np.array_equal(ours.data[:, :8], theirs.data[:, :8])
    dt = (ours.t - ours.t[0]) - (theirs.t - theirs.t[0])     # BLF keeps its start time to the ms only
    assert np.abs(dt).max() < 5e-6, np.abs(dt).max()
    rate = (N - 1) / (theirs.t[-1] - theirs.t[0])
    print(f"\n{N} frames at {rate:.0f} frames/s (cangen -c {BURST}, {send_s:.1f} s; recorder stalled {STALL_S} s) "
          f"recorded in order, as candump saw them; {err.strip().splitlines()[-1]}")
