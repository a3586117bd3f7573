"""Log tooling: decode (vectorized, checked against cantools), plot, record and replay.

A short reference run (launch and the 1-2 power-on upshift, 6 s) is made once per session.
Fixtures in tests/data/ (made from that run):

* ``short_head.log`` -- its first 400 frames, as ``write_can_log`` wrote them;
* ``short_head_corrupt.log`` -- the same 400 frames with bad lines, unknown ids, a wrong
  DLC, a bad CRC and a remote frame inserted between them (:data:`BAD_LINES` etc.), and a
  truncated last line without newline.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import can
import cantools
import numpy as np
import pytest

from dbc import VIRTUAL_TIME_MESSAGES, frame_crc, load_database
from hil.cli import main
from hil.logs.decode import decode_frames, decode_log, resolve_signals
from hil.logs.io import FLAG_EXT, FLAG_RTR, LogError, frame_bits, message_bits, read_frames, write_frames
from hil.logs.record import Recorder
from hil.rig.runner import write_can_log, write_trace_csv, run_lockstep
from hil.rig.scenario import parse_scenario

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).resolve().parents[1]

SCENARIO = """
name = "logs_short"
description = "Launch at 80 % APP and the 1-2 power-on upshift: the reference run of the log tooling tests."
duration_s = 6.0
app_pct = [[0.0, 0.0], [0.5, 80.0]]
"""

#: lines of short_head_corrupt.log that are not frames at all
BAD_LINES = {
    "(0.070000) vcan0 120#1F0000000",                     # odd number of hex digits
    "(0.0800",                                             # truncated
    "this is not a candump line",
    "(0.090000) vcan0 1G0#0000000000000000 R",            # bad identifier
    "(0.130000) vcan0 100#9B10800C20333100 R extra",      # 5 fields
    "(0.140000) vcan0 100#9B10800C20333100AA R",          # 9 data bytes
    "(nan) vcan0 100#9B10800C20333100 R",                 # NaN time
    "(0.5000",                                             # last line, cut off
}
UNKNOWN_ID_LINES = {"(0.100000) vcan0 555#0011223344556677 R",
                    "(0.110000) vcan0 00000123#0011223344556677 R"}
WRONG_DLC_LINES = {"(0.060000) vcan0 100#9B10800C2033 R"}
BAD_CRC_LINES = {"(0.240000) vcan0 1A0#3318A12103005C2C R"}
REMOTE_LINES = {"(0.120000) vcan0 100#R R"}


@pytest.fixture(scope="session")
def ref(tmp_path_factory):
    result = run_lockstep(parse_scenario(SCENARIO, "logs_short.toml"))
    d = tmp_path_factory.mktemp("logs_short")
    write_trace_csv(result.trace, d / "trace.csv")
    write_can_log(result.log, d / "can.log")
    return SimpleNamespace(dir=d, log=d / "can.log", trace=result.trace, frames=read_frames(d / "can.log"))


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()


# --------------------------------------------------------------------------
# reading and decoding
# --------------------------------------------------------------------------

def test_read_matches_python_can(ref):
    fr = ref.frames
    msgs = list(can.LogReader(str(ref.log)))
    assert len(fr) == len(msgs) > 4000
    assert not fr.problems
    assert fr.can_id.tolist() == [m.arbitration_id for m in msgs]
    assert fr.t.tolist() == [m.timestamp for m in msgs]
    assert [bytes(fr.data[i, :fr.length[i]]) for i in range(len(fr))] == [bytes(m.data) for m in msgs]
    assert fr.message(0).equals(msgs[0], timestamp_delta=None, check_channel=False)


def test_decode_is_bit_exact_with_cantools(ref):
    """Every signal of every message of every frame: raw values identical, physical equal."""
    db = load_database()
    fr = ref.frames
    res = decode_frames(fr)
    assert res.n_rejected == 0 and res.n_valid == len(fr) == res.n_decoded
    assert set(res.messages) == {m.name for m in db.messages} - set(VIRTUAL_TIME_MESSAGES)
    checked = 0
    for name, dm in res.messages.items():
        msg = db.get_message_by_name(name)
        assert len(dm.index) == int(np.count_nonzero(fr.can_id == msg.frame_id))
        for j, i in enumerate(dm.index):
            payload = bytes(fr.data[i, :8])
            raw = msg.decode(payload, decode_choices=False, scaling=False)
            phys = msg.decode(payload, decode_choices=False, scaling=True)
            for sig in msg.signals:
                assert dm.raw[sig.name][j] == raw[sig.name], (name, sig.name, j)
                assert dm.phys[sig.name][j] == phys[sig.name], (name, sig.name, j)
                checked += 1
    assert checked > 30000


MIXED_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 1 Mixed: 8 A
 SG_ MotU12 : 7|12@0+ (0.5,10) [0|0] "" B
 SG_ MotS9 : 19|9@0- (1,0) [0|0] "" B
 SG_ IntS7 : 33|7@1- (0.25,-3) [0|0] "" B
 SG_ IntU1 : 40|1@1+ (1,0) [0|1] "" B
 SG_ IntS15 : 41|15@1- (0.1,0) [0|0] "" B
 SG_ MotU8 : 63|8@0+ (1,0) [0|0] "" B
BO_ 2 Floats: 8 A
 SG_ F32 : 0|32@1- (1,0) [0|0] "" B
 SG_ F32s : 32|32@1- (2,1) [0|0] "" B
BO_ 3 Wide: 8 A
 SG_ U64 : 0|64@1+ (1,0) [0|0] "" B
BO_ 4 MotWide: 8 A
 SG_ M64 : 7|64@0- (1,0) [0|0] "" B
BO_ 5 Short: 3 A
 SG_ S20 : 2|20@1- (3,1) [0|0] "" B
BO_ 6 Muxed: 8 A
 SG_ Sel M : 0|8@1+ (1,0) [0|0] "" B
 SG_ ValA m0 : 8|16@1+ (0.1,0) [0|0] "" B
 SG_ ValB m1 : 8|16@1- (1,0) [0|0] "" B
SIG_VALTYPE_ 2 F32 : 1;
SIG_VALTYPE_ 2 F32s : 1;
"""


def test_decode_motorola_signed_float_multiplexed_vs_cantools(tmp_path):
    """The extraction in general (not only our Intel DBC) against cantools on random payloads."""
    db = cantools.database.load_string(MIXED_DBC, database_format="dbc", strict=False)
    rng = np.random.default_rng(7)
    msgs = []
    for k in range(3000):
        m = db.messages[k % len(db.messages)]
        data = bytearray(rng.integers(0, 256, m.length, dtype=np.uint8).tobytes())
        if m.name == "Muxed":
            data[0] = k % 3          # selector 2 selects nothing
        msgs.append(can.Message(timestamp=k * 1e-3, arbitration_id=m.frame_id, is_extended_id=False,
                                dlc=m.length, data=data))
    path = tmp_path / "mixed.log"
    write_frames(msgs, path)
    fr = read_frames(path)
    res = decode_frames(fr, db)
    assert res.n_rejected == 0
    for name, dm in res.messages.items():
        msg = db.get_message_by_name(name)
        for j, i in enumerate(dm.index):
            payload = bytes(fr.data[i, :msg.length])
            try:
                raw = msg.decode(payload, decode_choices=False, scaling=False)
                phys = msg.decode(payload, decode_choices=False, scaling=True)
            except cantools.database.DecodeError:          # multiplexer value without signals
                assert all(np.isnan(dm.raw[s.name][j]) for s in msg.signals)
                continue
            for sig in msg.signals:
                if sig.name not in raw:       # multiplexed signal not in this frame
                    assert np.isnan(dm.raw[sig.name][j])
                    continue
                ours, theirs = dm.raw[sig.name][j], raw[sig.name]
                if sig.is_float:
                    assert np.array_equal(np.float64(ours), np.float64(theirs), equal_nan=True)
                    assert np.array_equal(dm.phys[sig.name][j], np.float64(phys[sig.name]), equal_nan=True)
                else:
                    assert int(ours) == theirs, (name, sig.name, payload.hex())
                    assert dm.phys[sig.name][j] == float(phys[sig.name]), (name, sig.name, payload.hex())


def test_decode_matches_the_run_trace(ref):
    """CAN signals against the plant/TCM trace at the same 10 ms ticks, within half a DBC step."""
    tab = decode_log(ref.log, ["VehicleSpeed", "EngineSpeed", "InputShaft1Speed", "CurrentGear",
                               "TargetGear", "ShiftPhase", "ClutchForceC2Actual", "VehicleAccelLong"],
                     period=0.01)
    tr = ref.trace
    assert len(tab["t_s"]) == len(tr["t_s"])
    assert np.allclose(tab["t_s"], tr["t_s"], atol=1e-9)
    half = {"VehicleSpeed": ("v_kmh", 0.005), "EngineSpeed": ("engine_rpm", 0.125),
            "InputShaft1Speed": ("input1_rpm", 0.125), "ClutchForceC2Actual": ("force_c2_n", 0.25),
            "VehicleAccelLong": ("accel_m_s2", 0.05)}
    for sig, (col, tol) in half.items():
        err = np.abs(tab[sig] - tr[col])
        assert err.max() <= tol + 1e-9, (sig, err.max())
    for sig, col in (("CurrentGear", "gear"), ("TargetGear", "target_gear"), ("ShiftPhase", "shift_phase")):
        assert np.array_equal(tab[sig], tr[col]), sig
    assert tab["VehicleSpeed"].max() > 50 and set(np.unique(tab["CurrentGear"])) == {1, 2}
    assert (tab["ShiftPhase"] != 0).any()


def test_per_frame_layout_carries_last_values(ref):
    tab = decode_log(ref.log, ["EngineSpeed", "VehicleSpeed"])
    res = tab.result
    ecm, abs_ = res.messages["ECM_EngineData"], res.messages["ABS_VehicleData"]
    assert len(tab["t_s"]) == len(ecm.index) + len(abs_.index)
    first_abs = int(abs_.index[0])
    # rows before the first ABS frame have no vehicle speed yet
    n_before = int(np.count_nonzero(ecm.index < first_abs))
    assert np.isnan(tab["VehicleSpeed"][:n_before]).all() and not np.isnan(tab["VehicleSpeed"][n_before:]).any()
    # every row carries the latest ECM value
    rows = np.sort(np.concatenate((ecm.index, abs_.index)))
    k = np.searchsorted(ecm.index, rows, side="right") - 1
    assert np.array_equal(tab["EngineSpeed"], ecm.phys["EngineSpeed"][k])


def test_decode_a_million_frames(ref):
    """A log of ~1e6 frames decodes whole, every frame. The speed is a figure for
    bench/decode.py (against cantools, same run) and `dct-hil decode FILE --stats`, not a test."""
    fr = ref.frames
    big = fr.select(np.tile(np.arange(len(fr)), int(np.ceil(1_000_000 / len(fr)))))
    decode_frames(big.select(np.arange(1000)))            # warm-up
    t = time.perf_counter()
    res = decode_frames(big)
    dt = time.perf_counter() - t
    rate = len(big) / dt
    print(f"\ndecode throughput: {len(big)} frames in {dt:.3f} s = {rate:,.0f} frames/s")
    assert res.n_decoded == len(big) and res.n_rejected == 0


def test_unknown_signal_and_e2e_default(ref):
    db = load_database()
    cols = [c for c, _, _ in resolve_signals(db)]
    assert "EngineSpeed" in cols and not any(c.endswith(("_CRC", "_Counter")) for c in cols)
    assert resolve_signals(db, ["TCM_Status.ShiftPhase", "EngData_Counter"])[1][0] == "EngData_Counter"
    with pytest.raises(LogError, match="EngineSpeed"):
        resolve_signals(db, ["EngineSped"])


def test_decode_cli_csv(ref, tmp_path, capsys):
    out = tmp_path / "out.csv"
    assert main(["decode", str(ref.log), "--signals", "EngineSpeed,VehicleSpeed,CurrentGear", "-o", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "t_s,EngineSpeed,VehicleSpeed,CurrentGear"
    tab = decode_log(ref.log, ["EngineSpeed", "VehicleSpeed", "CurrentGear"])
    assert len(lines) - 1 == len(tab["t_s"])
    arr = np.genfromtxt(out, delimiter=",", skip_header=1)
    for j, col in enumerate(("t_s", "EngineSpeed", "VehicleSpeed", "CurrentGear")):
        assert np.allclose(arr[:, j], tab[col], equal_nan=True, atol=1e-6), col
    assert lines[1].split(",")[2] == ""                  # no vehicle speed before its first frame
    err = capsys.readouterr().err
    assert "frames read" in err and "Traceback" not in err

    assert main(["decode", str(ref.log), "--signals", "VehicleSpeed", "--period", "0.5"]) == 0
    csv = capsys.readouterr().out.splitlines()
    assert csv[0] == "t_s,VehicleSpeed" and csv[1] == "0.000000,0.0" and csv[-1].startswith("6.000000,")
    assert len(csv) == 1 + 13


# --------------------------------------------------------------------------
# formats
# --------------------------------------------------------------------------

def _same_frames(a, b, t_tol=2e-6):
    assert len(a) == len(b)
    assert np.array_equal(a.can_id, b.can_id)
    assert np.array_equal(a.length, b.length)
    assert np.array_equal(a.data[:, :8], b.data[:, :8])
    assert np.array_equal(a.flags & (FLAG_EXT | FLAG_RTR), b.flags & (FLAG_EXT | FLAG_RTR))
    assert np.abs((a.t - a.t0) - (b.t - b.t0)).max() <= t_tol


def test_log_asc_blf_round_trip(ref, tmp_path):
    src = ref.frames
    asc, blf, log2 = tmp_path / "x.asc", tmp_path / "x.blf", tmp_path / "x.log"
    assert write_frames(src, asc) == len(src)
    a = read_frames(asc)
    assert not a.problems
    _same_frames(src, a)
    write_frames(a, blf)
    b = read_frames(blf)
    assert not b.problems
    _same_frames(src, b)
    write_frames(b, log2)
    _same_frames(src, read_frames(log2))
    # python-can's own readers agree
    assert [m.arbitration_id for m in can.BLFReader(str(blf))] == src.can_id.tolist()
    # and the decode is the same from every format
    t_log, t_blf = decode_log(ref.log, ["VehicleSpeed", "ShiftPhase"]), decode_log(blf, ["VehicleSpeed", "ShiftPhase"])
    assert np.array_equal(t_log["VehicleSpeed"], t_blf["VehicleSpeed"], equal_nan=True)
    assert np.allclose(t_log["t_s"], t_blf["t_s"], atol=2e-6)


def test_corrupt_candump_counts_and_keeps_good_frames(capsys):
    path = DATA / "short_head_corrupt.log"
    clean = read_frames(DATA / "short_head.log")
    fr = read_frames(path)
    lines = _lines(path)
    expected_bad = {i + 1 for i, text in enumerate(lines) if text in BAD_LINES}
    assert len(expected_bad) == len(BAD_LINES)
    assert fr.problem_counts == {"bad_line": len(BAD_LINES)}
    assert {int(p.where.split()[1]) for p in fr.problems} == expected_bad
    assert all(p.path == str(path) for p in fr.problems)

    res = decode_frames(fr)
    assert res.rejected == {"unknown_id": 2, "wrong_dlc": 1, "checksum": 1, "not_data_frame": 1}
    assert lines[fr.where[res.first_rejected["checksum"]] - 1] in BAD_CRC_LINES
    assert lines[fr.where[res.first_rejected["wrong_dlc"]] - 1] in WRONG_DLC_LINES
    assert lines[fr.where[res.first_rejected["unknown_id"]] - 1] in UNKNOWN_ID_LINES
    assert lines[fr.where[res.first_rejected["not_data_frame"]] - 1] in REMOTE_LINES
    # all 400 good frames, decoded exactly as from the clean file
    ok = decode_frames(clean)
    assert res.n_decoded == ok.n_decoded == len(clean) == 400
    for name, dm in ok.messages.items():
        for sig, v in dm.raw.items():
            assert np.array_equal(res.messages[name].raw[sig], v)

    assert main(["decode", str(path), "-o", os.devnull]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"{path}: 8 bad lines skipped (first: line {min(expected_bad)}" in err
    for text in ("unknown id", "wrong DLC", "bad CRC", "not a data frame"):
        assert text in err


def test_corrupt_asc_lines_are_named_and_skipped(ref, tmp_path):
    sub = ref.frames.select(np.arange(300))
    good = tmp_path / "good.asc"
    write_frames(sub, good)
    lines = good.read_text().splitlines(keepends=True)
    first = next(i for i, l in enumerate(lines) if " Rx " in l)
    bad = list(lines)
    bad[first + 10] = bad[first + 10].split(" Rx ")[0] + "\n"                # truncated after the id
    bad[first + 20] = bad[first + 20].replace(" d 8 ", " d 8 ZZ ", 1)        # not hex
    bad[first + 30] = "garbage in the middle\n"
    bad[first + 40] = bad[first + 40].rsplit(" ", 4)[0] + "\n"               # data cut short
    path = tmp_path / "bad.asc"
    path.write_text("".join(bad))
    fr = read_frames(path)
    assert len(fr) == 296
    where = sorted(int(p.where.split()[1]) for p in fr.problems)
    assert where == [first + 11, first + 21, first + 31, first + 41]
    keep = np.setdiff1d(np.arange(300), [10, 20, 30, 40])
    assert np.array_equal(fr.data, sub.data[keep]) and np.array_equal(fr.can_id, sub.can_id[keep])


def test_truncated_and_corrupt_blf(ref, tmp_path, capsys):
    blf = tmp_path / "x.blf"
    write_frames(ref.frames, blf)
    raw = blf.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(raw[: len(raw) * 2 // 3])
    fr = read_frames(cut)
    assert 0 < len(fr) < len(ref.frames)
    assert fr.problem_counts["read_error"] == 1 and "truncated" in fr.problems[0].reason
    _same_frames(ref.frames.select(np.arange(len(fr))), fr)
    assert main(["decode", str(cut), "-o", os.devnull]) == 0
    err = capsys.readouterr().err
    assert "truncated" in err and str(cut) in err and "Traceback" not in err

    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"not a blf file" * 10)
    assert main(["decode", str(junk)]) == 2
    err = capsys.readouterr().err
    assert "junk.blf" in err and "not a readable BLF" in err and "Traceback" not in err


@pytest.mark.parametrize("name, needle", [("nothing.log", "no such file"), ("x.canlog", "unknown log format"),
                                          ("dir", "directory")])
def test_unreadable_inputs_are_usage_errors(tmp_path, capsys, name, needle):
    p = tmp_path / name
    if name == "x.canlog":
        p.write_text("(0.0) vcan0 100#00\n")
    if name == "dir":
        p = tmp_path / "dir.log"
        p.mkdir()
    assert main(["decode", str(p)]) == 2
    err = capsys.readouterr().err
    assert needle in err and str(p) in err and "Traceback" not in err


def test_dbc_mismatch_is_reported(ref, tmp_path, capsys):
    sub = ref.frames.select(np.arange(500))
    foreign = [can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id + 0x400, data=m.data,
                           is_extended_id=False) for m in sub.messages()]
    path = tmp_path / "foreign.log"
    write_frames(foreign, path)
    assert main(["decode", str(path), "-o", os.devnull]) == 2          # nothing in it is of this bus
    err = capsys.readouterr().err
    assert "none of the 500 frames" in err and "right --dbc" in err
    assert main(["decode", str(path), "--dbc", str(tmp_path / "none.dbc")]) == 2
    assert "none.dbc" in capsys.readouterr().err


def test_bad_crc_is_checked_with_frame_crc(ref):
    """A frame whose CRC frame_crc says is wrong is skipped; fixing it brings it back."""
    fr = ref.frames.select(np.arange(200))
    i = int(np.flatnonzero(fr.can_id == 0x100)[3])
    fr.data[i, 3] ^= 0x01
    assert decode_frames(fr).rejected["checksum"] == 1
    fr.data[i, 0] = frame_crc(0x100, bytes(fr.data[i, :8]))
    assert decode_frames(fr).rejected["checksum"] == 0


# --------------------------------------------------------------------------
# record and replay on virtual buses
# --------------------------------------------------------------------------

def test_frame_bits():
    assert frame_bits(8) == 135 and frame_bits(0) == 55 and frame_bits(8, extended=True) == 160
    assert frame_bits(8, worst_case_stuffing=False) == 111
    assert message_bits(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)) == 135


def _window(frames, start, end):
    rel = frames.t - frames.t0
    return np.flatnonzero((rel >= start - 1e-9) & (rel <= end + 1e-9))


@pytest.mark.realtime
def test_record_replay_timing_on_virtual_buses(ref, tmp_path, capsys):
    """Replay (CLI) onto a virtual bus, record (Notifier + writer) on another instance."""
    src = ref.frames
    chan = f"logs-test-{os.getpid()}-timing"
    out = tmp_path / "rec.blf"
    bus = can.Bus(interface="virtual", channel=chan)
    rec = Recorder(bus, str(out)).start()
    try:
        assert main(["replay", str(ref.log), "-i", "virtual", "-c", chan, "--start", "4.0", "--end", "5.0"]) == 0
        assert main(["replay", str(ref.log), "-i", "virtual", "-c", chan, "--start", "2.0", "--end", "3.0",
                     "--speed", "2"]) == 0
        time.sleep(0.2)
    finally:
        rec.stop()
        bus.shutdown()
    err = capsys.readouterr().err
    assert "timing error" in err and "Traceback" not in err
    got = read_frames(out)
    w1, w2 = _window(src, 4.0, 5.0), _window(src, 2.0, 3.0)
    assert len(got) == len(w1) + len(w2) > 1500
    for k, (w, speed) in enumerate(((w1, 1.0), (w2, 2.0))):
        part = got.select(np.arange(0, len(w1)) if k == 0 else np.arange(len(w1), len(got)))
        assert np.array_equal(part.can_id, src.can_id[w]) and np.array_equal(part.data, src.data[w])
        rec_rel = part.t - part.t[0]                 # virtual bus: stamped at send
        log_rel = (src.t[w] - src.t[w][0]) / speed
        e = rec_rel - log_rel
        e = np.abs(e - np.median(e))                 # a late first frame shifts all; not a timing error
        print(f"\nspeed {speed}: |timing error| median {1e3 * np.median(e):.3f} ms, "
              f"p95 {1e3 * np.percentile(e, 95):.3f} ms, max {1e3 * e.max():.3f} ms")
        # behaviour, not a figure (bench/record.py measures the timing): the frames keep their
        # spacing -- a replay that sent the window at once would be ~1 s / speed off, one that
        # drifted would fail the slope below -- with room for a shared CI machine's scheduling
        assert np.percentile(e, 95) < 0.01, (np.percentile(e, 95), err)
        assert e.max() < 0.1, (e.max(), err)
        # the window plays at --speed: recorded time against log time has slope 1 (a fit, so one
        # late frame does not decide it), and lasts 1 s / speed. 1 %: a few late frames near the
        # window's end tilt the fit (seen: 1.0053 over the 0.5 s window, the replay reporting a
        # max timing error of 2.9 ms); a wrong speed or a schedule that drifts is far beyond it
        slope = np.polyfit(log_rel, rec_rel, 1)[0]
        assert abs(slope - 1.0) < 0.01, (slope, err)
        assert abs(log_rel[-1] - 1.0 / speed) < 0.02


@pytest.mark.realtime
def test_replay_filters_loops_and_channel_map(ref, tmp_path, capsys):
    src = ref.frames
    chan = f"logs-test-{os.getpid()}-filters"
    other = chan + "-mapped"
    b1, b2 = can.Bus(interface="virtual", channel=chan), can.Bus(interface="virtual", channel=other)
    r1, r2 = Recorder(b1, str(tmp_path / "a.log")).start(), Recorder(b2, str(tmp_path / "b.log")).start()
    try:
        assert main(["replay", str(ref.log), "-i", "virtual", "-c", chan, "--end", "0.5", "--speed", "10",
                     "--nodes", "ECM", "--ids", "0x1a0", "--loop", "2", "-q"]) == 0
        time.sleep(0.05)
        assert main(["replay", str(ref.log), "-i", "virtual", "-c", chan, "--start", "1", "--end", "1.2",
                     "--speed", "10", "--channel-map", f"vcan0={other}", "-q"]) == 0
        time.sleep(0.2)
    finally:
        r1.stop(), r2.stop()
        b1.shutdown(), b2.shutdown()
    a, b = read_frames(tmp_path / "a.log"), read_frames(tmp_path / "b.log")
    w = _window(src, 0.0, 0.5)
    sel = w[np.isin(src.can_id[w], [0x100, 0x300, 0x1A0])]
    assert set(a.can_id.tolist()) == {0x100, 0x300, 0x1A0}
    assert len(a) == 2 * len(sel)
    assert np.array_equal(a.data, np.concatenate((src.data[sel], src.data[sel])))
    assert np.array_equal(b.data, src.data[_window(src, 1.0, 1.2)])
    err = capsys.readouterr().err
    assert err.count("frames sent") == 2

    for bad, needle in ((["--nodes", "XYZ"], "no node 'XYZ'"), (["--ids", "0xZZ"], "0xZZ"),
                        (["--speed", "0"], "--speed"), (["--start", "99"], "no frame matches"),
                        (["--channel-map", "nonsense"], "LOG_CHANNEL=BUS_CHANNEL")):
        assert main(["replay", str(ref.log), "-i", "virtual", "-c", chan, *bad]) == 2
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err, (bad, err)


@pytest.mark.realtime
def test_record_cli_duration_and_bus_load(tmp_path, capsys, monkeypatch):
    chan = f"logs-test-{os.getpid()}-record"
    out = tmp_path / "rec.asc"
    n = 200

    def send():
        time.sleep(0.3)
        with can.Bus(interface="virtual", channel=chan) as tx:
            for k in range(n):
                tx.send(can.Message(arbitration_id=0x100 + k % 3, data=bytes([k % 256] * 8), is_extended_id=False))
                time.sleep(0.001)

    th = threading.Thread(target=send)
    th.start()
    assert main(["record", "-i", "virtual", "-c", chan, "-o", str(out), "--duration", "1.2"]) == 0
    th.join()
    got = read_frames(out)
    assert len(got) == n and not got.problems
    assert got.data[:, 0].tolist() == [k % 256 for k in range(n)]
    err = capsys.readouterr().err
    assert "\rrecord:" in err and "bus load" in err and f"record: {n} frames in" in err
    assert main(["record", "-i", "virtual", "-c", chan, "-o", str(tmp_path / "x.nope")]) == 2
    assert "x.nope" in capsys.readouterr().err
    # interface and channel from python-can's configuration, as python-can's tools do
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", chan)
    assert main(["record", "-o", str(tmp_path / "cfg.log"), "--duration", "0.1", "-q"]) == 0
    assert "recording virtual " + chan in capsys.readouterr().err
    assert len(read_frames(tmp_path / "cfg.log")) == 0


@pytest.mark.realtime
def test_record_subprocess_stops_cleanly_on_sigterm(tmp_path):
    out = tmp_path / "sig.blf"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "hil", "record", "--interface", "virtual",
                             "--channel", "sigterm-test", "-o", str(out)],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, env=env)
    try:
        line = proc.stderr.readline().decode()        # printed once the signal handlers are in place
        assert "recording" in line, line
        time.sleep(0.6)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = err.decode()
    assert proc.returncode == 0, err
    assert "stopped by SIGTERM" in err and "Traceback" not in err
    fr = read_frames(out)                       # complete: the header's size matches the file
    assert len(fr) == 0 and not fr.problems
    assert list(can.BLFReader(str(out))) == []


class _NoWaitEvent(threading.Event):
    def wait(self, timeout=None):
        raise AssertionError("the main thread blocked in Event.wait on the event a signal handler sets")


@pytest.mark.realtime
def test_record_loop_never_blocks_in_event_wait():
    """StopSignals' handler runs in the main thread and takes the event's lock; a main thread
    inside Event.wait can hold that lock when the signal lands, and then the handler deadlocks.
    The record loop polls instead (hil.logs.record.wait_polling)."""
    from hil.logs.record import StopSignals, record

    class Rec:
        _listener_error = None
        stopped = False

        def start(self):
            self.t_start = time.monotonic()

        def stop(self):
            self.stopped = True

    stop, rec = _NoWaitEvent(), Rec()
    with StopSignals(stop) as sigs:
        timer = threading.Timer(0.15, lambda: os.kill(os.getpid(), signal.SIGTERM))
        timer.start()
        try:
            assert record(rec, 5.0, stop, None, interval=0.5) == "stop"
        finally:
            timer.cancel()
            timer.join()              # a SIGTERM after the handler is gone would end pytest
    assert sigs.received == "SIGTERM" and rec.stopped


@pytest.mark.realtime
def test_record_stops_on_sigterm_right_after_sigcont(tmp_path):
    """SIGSTOP long enough for the loop's wait to time out, then SIGCONT and SIGTERM at once: the
    signal lands as the main thread wakes up. It used to hang for good about one time in five."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for k in range(3):
        out = tmp_path / f"stop{k}.log"
        proc = subprocess.Popen([sys.executable, "-m", "hil", "record", "--interface", "virtual",
                                 "--channel", f"sigcont-{k}", "-o", str(out), "-q"],
                                cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, env=env)
        try:
            assert "recording" in proc.stderr.readline().decode()
            time.sleep(0.2)
            proc.send_signal(signal.SIGSTOP)
            time.sleep(0.8)
            proc.send_signal(signal.SIGCONT)
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0 and "stopped by SIGTERM" in err.decode(), (k, proc.returncode, err)


# --------------------------------------------------------------------------
# plot
# --------------------------------------------------------------------------

def _png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000


def test_plot_from_run_dir_and_from_log(ref, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    a, b, c = tmp_path / "run.png", tmp_path / "log.png", tmp_path / "zoom.png"
    assert main(["plot", str(ref.dir), "-o", str(a)]) == 0
    assert main(["plot", str(ref.log), "-o", str(b)]) == 0
    assert main(["plot", str(ref.dir / "trace.csv"), "-o", str(c), "--start", "3.8", "--end", "5.2"]) == 0
    for p in (a, b, c):
        _png(p)
    err = capsys.readouterr().err
    assert "plant trace" in err and "CAN signals" in err
    assert main(["plot", str(tmp_path / "nothing"), "-o", str(tmp_path / "x.png")]) == 2
    assert main(["plot", str(ref.dir), "-o", str(tmp_path / "y.png"), "--start", "50"]) == 2
    err = capsys.readouterr().err
    assert "nothing" in err and "--start" in err and "Traceback" not in err


def test_record_and_replay_refuse_multicast_that_would_leave_the_machine(tmp_path):
    """The same loopback-route check as the nodes: checked before any socket opens, so nothing is
    sent here (where the multicast route goes out of the network interface)."""
    import shutil
    import subprocess
    import sys
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2) to check routes")
    route = subprocess.run(["ip", "route", "get", "239.74.163.2"], capture_output=True, text=True).stdout
    if " dev lo" in route:
        pytest.skip("this namespace routes multicast via loopback: nothing to refuse")
    log = Path(__file__).parent / "data" / "short_head.log"
    for cmd in (["replay", str(log)], ["record", "-o", str(tmp_path / "x.log"), "--duration", "1"]):
        p = subprocess.run([sys.executable, "-m", "hil", *cmd, "-i", "udp_multicast", "-c", "239.74.163.2"],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and "refusing group" in p.stderr, (cmd, p.stderr)
