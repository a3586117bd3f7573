"""Does ``dct-hil record`` lose anything at full HS-CAN load, and does ``dct-hil replay`` keep time?

    python bench/record.py                      # 120 s at 4000 frames/s, .blf (SIGINT) and .log (SIGTERM)
    python bench/record.py --duration 600       # ten minutes
    python bench/record.py --sender python      # a python sender (absolute deadlines) instead of replay
    python bench/record.py --formats blf --rate 3000 --keep /tmp/rec
    python bench/record.py --rcvbuf 0           # the default receive buffer (net.core.rmem_default)

On udp_multicast inside a private network namespace (the script re-executes itself under
``unshare -n`` with loopback multicast, hil.rig.buses.netns_argv; nothing leaves the machine):

* a log of N = rate x duration 8-byte frames (id 0x123, bytes 0-3 a 32-bit little-endian sequence
  number, bytes 4-7 the same XOR 0xA5A5A5A5, t = k / rate) is generated;
* two ``dct-hil record`` subprocesses record the group at the same time, one into ``.blf``,
  one into ``.log`` (candump -L);
* ``dct-hil replay`` plays the log (or, with ``--sender python``, an in-process sender on
  absolute deadlines); its timing error report is printed;
* one second after the last frame, the ``.blf`` recorder gets SIGINT (Ctrl-C), the ``.log`` one
  SIGTERM; each file is read back with hil.logs.io.read_frames.

Printed per recorder: frames sent, recorded, lost, duplicated, out of order (a sequence number
lower than its predecessor), corrupt payloads, the bus load it reported (live status lines during
the send window, and its final mean), its CPU % during the send window (one core = 100 %), its exit
status and whether the file was complete and readable after the signal; plus the namespace's UDP
receive-buffer drops (``/proc/net/snmp`` RcvbufErrors: the namespace is private, so these are
ours), the arrival timing the recorders saw against the log's schedule, and the machine's load
average at start and end (sampled every second, max too). The machine is shared: read the figures
beside its load.

Bus load: 4000 frames/s of 8-byte frames is 108 % of 500 kbit/s by the recorder's estimate
(worst-case bit stuffing, 135 bit/frame; 111 bit without stuffing: 89 %): "full load" and a little
more, which a virtual bus permits.

Measured on the shared 2-core machine (python bench/record.py, 120 s, 480000 frames):

* before the fixes, load average 5.0 (mean): .blf lost 3728, .log 3020, every one a kernel drop
  of the recorder's socket (the default 208 KiB receive buffer is ~60 ms of this bus; the
  recorders used 13 % CPU, i.e. they were stalled, not too slow); replay timing error p99 63 ms,
  max 288 ms (full garbage collections over its cache of messages);
* after (16 MiB receive buffer, catch-up on stop, replay keeps no messages), load 2.4: nothing
  lost, duplicated or reordered in either file, both complete after SIGINT / SIGTERM; recorders
  14-21 % CPU; replay p99 1.6 ms, max 19.5 ms (the machine's scheduling: the other load).
"""
from __future__ import annotations

import argparse
import os
import re
import resource
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.rig.buses import DEFAULT_UDP_GROUP, BusError, check_multicast_local, netns_argv, netns_available  # noqa: E402
from hil.logs.io import read_frames  # noqa: E402

sys.path.insert(0, str(ROOT / "tests"))
from bg_process import Bg  # noqa: E402  (the tests' background process, stderr to a file)

#: the recorders' and the sender's environment: their status lines reach the file at once
ENV = dict(os.environ, PYTHONUNBUFFERED="1")

IN_NETNS = "DCT_HIL_BENCH_RECORD_NETNS"
FRAME_ID = 0x123
XOR = 0xA5A5A5A5
SIGNAL_OF = {"blf": signal.SIGINT, "log": signal.SIGTERM, "asc": signal.SIGTERM}
CLK_TCK = os.sysconf("SC_CLK_TCK")


# ---- the traffic ---------------------------------------------------------------------------------
def write_sequence_log(path: Path, n: int, rate: float, channel: str = "vcan0") -> None:
    """candump -L log of ``n`` frames at ``rate`` frames/s, payload: seq, seq ^ XOR (little-endian)."""
    with open(path, "w", buffering=1 << 20) as f:
        for k in range(n):
            f.write(f"({k / rate:.6f}) {channel} {FRAME_ID:03X}#{struct.pack('<II', k, k ^ XOR).hex().upper()} R\n")


def sequence_of(frames) -> tuple[np.ndarray, int]:
    """Sequence numbers of the test frames in ``frames`` and the number of corrupt payloads."""
    mine = frames.can_id == FRAME_ID
    d = np.ascontiguousarray(frames.data[mine, :8])
    seq = d[:, :4].copy().view("<u4").ravel()
    chk = d[:, 4:8].copy().view("<u4").ravel()
    corrupt = int(np.count_nonzero((seq ^ np.uint32(XOR)) != chk) + np.count_nonzero(frames.length[mine] != 8))
    return seq, corrupt + int(np.count_nonzero(~mine))


def sequence_stats(seq: np.ndarray, n_sent: int) -> dict:
    s = seq.astype(np.int64)
    valid = s[(s >= 0) & (s < n_sent)]
    uniq = np.unique(valid)
    return {"recorded": int(len(s)), "lost": int(n_sent - len(uniq)), "duplicated": int(len(valid) - len(uniq)),
            "out_of_order": int(np.count_nonzero(np.diff(s) < 0)), "foreign": int(len(s) - len(valid))}


def arrival_timing(frames, seq: np.ndarray, rate: float) -> dict | None:
    """Receive time vs the log's schedule (seq / rate), offset removed: |error| p50/p99/max in ms."""
    if len(seq) < 2:
        return None
    t = frames.t[frames.can_id == FRAME_ID]
    e = (t - t[0]) - (seq.astype(np.float64) - float(seq[0])) / rate
    e = np.abs(e - np.median(e)) * 1e3
    return {"p50": float(np.median(e)), "p99": float(np.percentile(e, 99)), "max": float(e.max()),
            "over_1ms": float(np.mean(e > 1.0)), "over_10ms": float(np.mean(e > 10.0))}


# ---- processes -----------------------------------------------------------------------------------
def cpu_seconds(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK     # utime + stime
    except (OSError, IndexError, ValueError):
        return None


def cpu_times() -> tuple[int, int] | None:
    """(all jiffies, steal jiffies) of the machine from /proc/stat."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        return sum(v[:8]), v[7]
    except (OSError, ValueError, IndexError):
        return None


def udp_rcvbuf_errors() -> int | None:
    """RcvbufErrors of this network namespace's UDP (datagrams dropped for a full receive buffer)."""
    try:
        lines = [ln.split() for ln in open("/proc/net/snmp") if ln.startswith("Udp:")]
        return int(lines[1][lines[0].index("RcvbufErrors")])
    except (OSError, IndexError, ValueError):
        return None


def socket_drops(pid: int) -> int | None:
    """Datagrams the kernel dropped for the UDP sockets of process ``pid`` (/proc/net/udp ``drops``)."""
    try:
        inodes = set()
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
        total, found = 0, False
        for name in ("/proc/net/udp", "/proc/net/udp6"):
            with open(name) as f:
                next(f)
                for ln in f:
                    parts = ln.split()
                    if parts[9] in inodes:
                        total += int(parts[-1])
                        found = True
        return total if found else None
    except (OSError, IndexError, ValueError, StopIteration):
        return None


class LoadSampler(threading.Thread):
    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.samples: list[float] = []
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.wait(1.0):
            self.samples.append(os.getloadavg()[0])


def python_sender(group: str, n: int, rate: float) -> np.ndarray:
    """Send the sequence on absolute deadlines (sleep, spin the last 0.3 ms); lateness per frame, s."""
    import can
    bus = can.Bus(interface="udp_multicast", channel=group, fd=False)
    late = np.empty(n)
    try:
        msgs = (can.Message(arbitration_id=FRAME_ID, is_extended_id=False, data=struct.pack("<II", k, k ^ XOR))
                for k in range(n))
        perf, sleep = time.perf_counter, time.sleep
        t0 = perf()
        for k, m in enumerate(msgs):
            deadline = t0 + k / rate
            now = perf()
            while now < deadline:
                if deadline - now > 3e-4:
                    sleep(deadline - now - 3e-4)
                now = perf()
            bus.send(m)
            late[k] = perf() - deadline
    finally:
        bus.shutdown()
    return late


# ---- output --------------------------------------------------------------------------------------
def live_loads(text: str, since_s: float, until_s: float) -> list[float]:
    """Bus loads (%) of the recorder's live status lines whose elapsed time falls in the window."""
    out = []
    for m in re.finditer(r"bus load\s+([\d.]+) % at \d+ kbit/s,\s+([\d.]+) s", text):
        if since_s <= float(m.group(2)) <= until_s:
            out.append(float(m.group(1)))
    return out


def fmt_ms(d: dict | None) -> str:
    if d is None:
        return "-"
    return (f"p50 {d['p50']:.3f} ms, p99 {d['p99']:.3f} ms, max {d['max']:.3f} ms; "
            f"{100 * d['over_1ms']:.2f} % of frames off by > 1 ms, {100 * d['over_10ms']:.2f} % by > 10 ms")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=120.0, help="seconds of traffic (default 120)")
    ap.add_argument("--rate", type=float, default=4000.0, help="frames per second (default 4000)")
    ap.add_argument("--formats", default="blf,log", help="recorders to run side by side (default blf,log)")
    ap.add_argument("--sender", choices=("replay", "python"), default="replay",
                    help="dct-hil replay of the generated log (default) or an in-process python sender")
    ap.add_argument("--group", default=DEFAULT_UDP_GROUP, help="udp_multicast group")
    ap.add_argument("--rcvbuf", type=int, metavar="BYTES",
                    help="passed to dct-hil record (0: the system's default receive buffer, as before the fix)")
    ap.add_argument("--fifo", type=int, metavar="PRIO",
                    help="run the replay sender under chrt -f PRIO (SCHED_FIFO). It spins (gaps < 0.3 ms), so "
                         "the kernel's RT throttling (95 %%) stalls it ~50 ms a second: worse tails, not better")
    ap.add_argument("--keep", metavar="DIR", help="keep the generated log, the recordings and stderr here")
    args = ap.parse_args(argv)

    if os.environ.get(IN_NETNS) != "1":
        why = netns_available()
        if why:
            print(f"bench/record.py: needs a private network namespace for udp_multicast: {why}", file=sys.stderr)
            return 2
        env = dict(os.environ, **{IN_NETNS: "1"})
        return subprocess.run(netns_argv([sys.executable, str(Path(__file__).resolve()),
                                          *(sys.argv[1:] if argv is None else argv)]), env=env).returncode
    try:
        check_multicast_local(args.group)          # inside the namespace: the group routes via lo
    except BusError as e:
        print(f"bench/record.py: {e}", file=sys.stderr)
        return 2

    formats = [f.strip().lstrip(".") for f in args.formats.split(",") if f.strip()]
    n = int(round(args.rate * args.duration))
    tmp_ctx = None if args.keep else tempfile.TemporaryDirectory(prefix="bench-record-")
    tmp = Path(args.keep or tmp_ctx.name)
    tmp.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    st0 = cpu_times()
    sampler = LoadSampler()
    sampler.start()
    print(f"bench/record.py: {n} frames at {args.rate:g} frames/s ({args.duration:g} s), udp_multicast "
          f"{args.group} in a private network namespace, sender {args.sender}"
          f"{' (SCHED_FIFO %d)' % args.fifo if args.fifo else ''}, recorders {', '.join(formats)}")
    print(f"machine: {os.cpu_count()} CPUs, load average at start {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}")

    src = tmp / "sequence.log"
    t = time.monotonic()
    write_sequence_log(src, n, args.rate)
    print(f"generated {src.name} in {time.monotonic() - t:.1f} s")
    py = sys.executable
    recs = {}
    for fmt in formats:
        out = tmp / f"recorded.{fmt}"
        out.unlink(missing_ok=True)
        recs[fmt] = (Bg([py, "-m", "hil", "record", "-i", "udp_multicast", "-c", args.group, "-o", str(out),
                         *([] if args.rcvbuf is None else ["--rcvbuf", str(args.rcvbuf)])],
                        tmp, f"record-{fmt}", env=ENV), out)
    t_rec0 = {}
    for fmt, (p, _) in recs.items():
        p.wait_for(r"record: recording", 60)
        t_rec0[fmt] = time.monotonic()             # ~ the recorder's elapsed 0 (its status lines' clock)
    time.sleep(0.5)
    rcv0 = udp_rcvbuf_errors()
    replay_report = None
    lateness = None
    if args.sender == "replay":
        fifo = ["chrt", "-f", str(args.fifo)] if args.fifo else []
        snd = Bg([*fifo, py, "-m", "hil", "replay", str(src), "-i", "udp_multicast", "-c", args.group, "-q"],
                 tmp, "replay", env=ENV)
        snd.wait_for(r"frames over", 120)          # printed just before the first frame
        cpu0 = {fmt: cpu_seconds(p.proc.pid) for fmt, (p, _) in recs.items()}
        t_send0 = time.monotonic()
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        rc_send = snd.wait()
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)     # only the sender was reaped in between
        snd_cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        text = snd.text()
        m = re.search(r"replay: (\d+ frames sent.*)", text)
        replay_report = m.group(1) if m else text.strip()
        if rc_send != 0:
            print(f"replay exited {rc_send}:\n{text}", file=sys.stderr)
    else:
        cpu0 = {fmt: cpu_seconds(p.proc.pid) for fmt, (p, _) in recs.items()}
        t_send0 = time.monotonic()
        lateness = python_sender(args.group, n, args.rate)
        rc_send = 0
        snd_cpu = None
    t_send1 = time.monotonic()
    cpu1 = {fmt: cpu_seconds(p.proc.pid) for fmt, (p, _) in recs.items()}
    time.sleep(1.0)                                   # the last datagrams reach the recorders
    rcv1 = udp_rcvbuf_errors()
    sock_drops = {fmt: socket_drops(p.proc.pid) for fmt, (p, _) in recs.items()}
    send_window = t_send1 - t_send0
    rows = {}
    for fmt, (p, out) in recs.items():
        sig = SIGNAL_OF.get(fmt, signal.SIGTERM)
        t_sig = time.monotonic()
        rc = p.stop(sig, 60)
        if p.killed:
            print(f"{p.name}: did not stop within 60 s: killed", file=sys.stderr)
        stop_s = time.monotonic() - t_sig
        text = p.text()
        final = re.search(r"record: (\d+) frames in ([\d.]+) s \(\d+ frames/s, mean bus load ([\d.]+) %\).*"
                          r"\(stopped by (\w+)\)", text)
        # the status lines inside the send window (their elapsed time counts from the recorder's start)
        live = live_loads(text, t_send0 - t_rec0[fmt] + 1.0, t_send1 - t_rec0[fmt] - 0.5)
        try:
            fr = read_frames(out)
            seq, corrupt = sequence_of(fr)
            st = sequence_stats(seq, n)
            readable = "yes" if not fr.problems else f"NO: {fr.problems[0]}"
            timing = arrival_timing(fr, seq, args.rate)
        except Exception as e:  # noqa: BLE001 - report it
            st, corrupt, readable, timing = None, None, f"NO: {type(e).__name__}: {e}", None
        c0, c1 = cpu0[fmt], cpu1[fmt]
        rows[fmt] = dict(sig=signal.Signals(sig).name, rc=rc, stop_s=stop_s, final=final, live=live, st=st,
                         corrupt=corrupt, readable=readable, timing=timing, drops=sock_drops[fmt],
                         cpu=None if c0 is None or c1 is None else 100.0 * (c1 - c0) / send_window,
                         size=out.stat().st_size if out.exists() else 0, text=text,
                         rcvbuf=(re.search(r"receive buffer (\d+ KiB)", text) or [None, "-"])[1])
    sampler.halt.set()
    load1 = os.getloadavg()
    st1 = cpu_times()

    print(f"sender: {args.sender}, exit {rc_send}, send window {send_window:.2f} s "
          f"(scheduled {args.duration:g} s)"
          + (f", sender CPU {100 * snd_cpu / send_window:.1f} % (its start-up included)" if snd_cpu is not None else ""))
    if replay_report:
        print(f"replay's timing report: {replay_report}")
    if lateness is not None:
        ms = lateness * 1e3
        print(f"python sender timing error (sent - scheduled): median {np.median(ms):.3f} ms, "
              f"p99 {np.percentile(ms, 99):.3f} ms, max {ms.max():.3f} ms")
    drops = None if rcv0 is None or rcv1 is None else rcv1 - rcv0
    print(f"UDP receive-buffer drops in the namespace during the run, all sockets: {drops}"
          + (" (the sender's own socket is in the group too and never reads: its drops are counted here)"
             if args.sender == "replay" else ""))
    w = 12
    print("\n" + "".ljust(34) + "".join(f".{fmt}".rjust(w + 10) for fmt in rows))

    def line(label, get):
        print(label.ljust(34) + "".join(str(get(r)).rjust(w + 10) for r in rows.values()))

    line("frames sent", lambda r: n)
    line("frames recorded", lambda r: r["st"]["recorded"] if r["st"] else "-")
    line("lost", lambda r: r["st"]["lost"] if r["st"] else "-")
    line("duplicated", lambda r: r["st"]["duplicated"] if r["st"] else "-")
    line("out of order", lambda r: r["st"]["out_of_order"] if r["st"] else "-")
    line("corrupt / foreign payloads", lambda r: r["corrupt"] if r["corrupt"] is not None else "-")
    line("bus load, live (median, max) %",
         lambda r: f"{np.median(r['live']):.1f}, {max(r['live']):.1f}" if r["live"] else "-")
    line("bus load, final mean %", lambda r: r["final"].group(3) if r["final"] else "-")
    line("recorder's own frame count", lambda r: r["final"].group(1) if r["final"] else "-")
    line("receive buffer (recorder says)", lambda r: r["rcvbuf"])
    line("socket drops (kernel, full rcvbuf)", lambda r: r["drops"] if r["drops"] is not None else "-")
    line("recorder CPU % (send window)", lambda r: f"{r['cpu']:.1f}" if r["cpu"] is not None else "-")
    line("stop signal", lambda r: r["sig"])
    line("stopped by (recorder says)", lambda r: r["final"].group(4) if r["final"] else "-")
    line("exit status", lambda r: r["rc"])
    line("time to stop after signal, s", lambda r: f"{r['stop_s']:.2f}")
    line("file size, bytes", lambda r: r["size"])
    line("file readable and complete", lambda r: r["readable"][:w + 8])
    for fmt, r in rows.items():
        if r["readable"] != "yes":
            print(f".{fmt}: {r['readable']}")
        if r["rc"] != 0 or "Traceback" in r["text"]:
            print(f".{fmt} recorder stderr:\n{r['text'][-2000:]}")
    for fmt, r in rows.items():
        print(f"on-the-bus timing vs the log's schedule (.{fmt}: kernel receive stamps, offset removed): "
              f"{fmt_ms(r['timing'])}")
    s = sampler.samples or [load1[0]]
    print(f"\nmachine: load average at end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} "
          f"(1-min, sampled every s during the run: mean {sum(s) / len(s):.2f}, max {max(s):.2f})"
          + (f"; CPU steal (the hypervisor ran others) {100 * (st1[1] - st0[1]) / max(1, st1[0] - st0[0]):.1f} %"
             if st0 and st1 else ""))
    if args.keep:
        print(f"files kept in {tmp}")
    else:
        tmp_ctx.cleanup()
    ok = all(r["st"] and r["st"]["lost"] == 0 and r["st"]["duplicated"] == 0 and r["st"]["out_of_order"] == 0
             and r["readable"] == "yes" and r["rc"] == 0 for r in rows.values()) and rc_send == 0
    print("result: " + ("no frame lost, duplicated or reordered; files complete" if ok else "FAILED (see above)"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
