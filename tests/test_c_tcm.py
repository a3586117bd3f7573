"""The reference TCM in C (examples/c_tcm/c_tcm.c): built with the system cc, its codec checked
against the DBC and ours, and the real thing on vcan0.

- build: ``cc -std=c99 -Wall -Wextra`` without a warning, as the program and as a shared library
  (``-DC_TCM_LIB``: no main, no SocketCAN), skipped with the reason where there is no cc or no
  ``linux/can.h``;
- codec, without SocketCAN: its CRC-8 (check value 0x4B) and the id-then-bytes-1..7 frame CRC, the
  frames it packs byte-identical to our Encoder's and decoded by our Receiver and by cantools, the
  frames our Encoder makes unpacked to the values given, its receive checks (DLC, CRC, counter,
  the E2E window) -- through ctypes, for every message it sends or reads;
- on vcan0 (marker ``socketcan``, under shared/tools/vcan-run in CI as tests/test_socketcan.py):
  case1 shortened to 15 s in virtual time (the car passes 100 km/h, shifts 1-2, 2-3, 3-4, two runs
  give byte-identical can.log and trace.csv), a lost frame in virtual time (limp-home, clutches
  open), and a short drive in real time on its own timer, ending by itself once the plant stops.
"""
from __future__ import annotations

import ctypes
import json
import os
import random
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cantools
import numpy as np
import pytest

from dbc import DBC_FILE, Encoder, Receiver, frame_crc, load_database
from hil.logs.io import read_frames

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "examples" / "c_tcm" / "c_tcm.c"
PY = sys.executable
IFACE = "vcan0"
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra"]
CC = shutil.which(os.environ.get("CC", "cc")) or shutil.which("cc") or shutil.which("gcc")


def _build_skip_reason() -> str | None:
    if CC is None:
        return ("no C compiler (cc) on this machine: apt-get install -y --no-install-recommends gcc libc6-dev "
                "linux-libc-dev (.ci/run does)")
    r = subprocess.run([CC, "-E", "-x", "c", "-"], input="#include <linux/can.h>\n#include <linux/can/raw.h>\n",
                       capture_output=True, text=True)
    if r.returncode != 0:
        return (f"no Linux SocketCAN headers for {CC} (linux/can.h): apt-get install -y --no-install-recommends "
                f"linux-libc-dev libc6-dev ({r.stderr.strip()[:200]})")
    return None


BUILD_SKIP = _build_skip_reason()
needs_cc = pytest.mark.skipif(BUILD_SKIP is not None, reason=BUILD_SKIP or "")


def _cc(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([CC, *CFLAGS, *extra, "-o", str(out), str(SRC)], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> dict:
    if BUILD_SKIP:
        pytest.skip(BUILD_SKIP)
    d = tmp_path_factory.mktemp("c_tcm")
    exe, lib = d / "c_tcm", d / "libc_tcm.so"
    return {"exe": exe, "lib": lib, "exe_run": _cc(exe), "lib_run": _cc(lib, "-shared", "-fPIC", "-DC_TCM_LIB")}


# ---- ctypes mirrors of the C structs (field order as in c_tcm.c) ----------------------------
class ClutchCmd(ctypes.Structure):
    _fields_ = [("sync_p1", ctypes.c_int), ("sync_p2", ctypes.c_int), ("force_c1", ctypes.c_double),
                ("force_c2", ctypes.c_double), ("sync_force_p1", ctypes.c_double), ("sync_force_p2", ctypes.c_double)]


class TorqueReq(ctypes.Structure):
    _fields_ = [("mode", ctypes.c_int), ("value", ctypes.c_double)]


_STATUS_INTS = ["current_gear", "target_gear", "shift_active", "shift_phase", "presel_p1", "presel_p2", "drive_mode",
                "shift_type", "fault_engine", "fault_vehicle", "fault_shafts", "fault_actuator", "fault_lever",
                "temp_warning", "temp_critical", "limp_home", "refused", "refuse_reason"]


class Status(ctypes.Structure):
    _fields_ = [(n, ctypes.c_int) for n in _STATUS_INTS] + [("temp_c1", ctypes.c_double), ("temp_c2", ctypes.c_double)]


class SimAck(ctypes.Structure):
    _fields_ = [("tick", ctypes.c_uint32)]


class ActFb(ctypes.Structure):
    _fields_ = [("sync_p1", ctypes.c_int), ("sync_p2", ctypes.c_int), ("force_c1", ctypes.c_double),
                ("force_c2", ctypes.c_double), ("temp_c1", ctypes.c_double), ("temp_c2", ctypes.c_double)]


class Shafts(ctypes.Structure):
    _fields_ = [("in1_rpm", ctypes.c_double), ("in2_rpm", ctypes.c_double), ("out_rpm", ctypes.c_double)]


class Engine(ctypes.Structure):
    _fields_ = [("running", ctypes.c_int), ("idle", ctypes.c_int), ("intervention", ctypes.c_int),
                ("speed_rpm", ctypes.c_double), ("torque_nm", ctypes.c_double), ("demand_nm", ctypes.c_double),
                ("app_pct", ctypes.c_double)]


class Vehicle(ctypes.Structure):
    _fields_ = [("brake_pressed", ctypes.c_int), ("speed_kmh", ctypes.c_double), ("brake_pct", ctypes.c_double),
                ("steering_deg", ctypes.c_double), ("accel", ctypes.c_double)]


class Lever(ctypes.Structure):
    _fields_ = [("position", ctypes.c_int), ("tip_up", ctypes.c_int), ("tip_down", ctypes.c_int)]


class SimClock(ctypes.Structure):
    _fields_ = [("mode", ctypes.c_int), ("tick", ctypes.c_uint32)]


class Rx(ctypes.Structure):
    _fields_ = [(n, ctypes.c_int) for n in ("seen", "age", "last_counter", "invalid", "good_run")] + \
               [("history", ctypes.c_uint)] + \
               [(n, ctypes.c_ulong) for n in ("crc_errors", "counter_errors", "dlc_errors", "range_errors")]


#: message -> (C struct, {C field: DBC signal})
SENT = {
    "TCM_ClutchCmd": ("pack_clutch_cmd", ClutchCmd, {
        "sync_p1": "SyncTargetP1", "sync_p2": "SyncTargetP2", "force_c1": "ClutchForceC1Setpoint",
        "force_c2": "ClutchForceC2Setpoint", "sync_force_p1": "SyncForceP1", "sync_force_p2": "SyncForceP2"}),
    "TCM_TorqueRequest": ("pack_torque_req", TorqueReq, {"mode": "TorqueRequestMode", "value": "TorqueRequestValue"}),
    "TCM_Status": ("pack_status", Status, {
        "current_gear": "CurrentGear", "target_gear": "TargetGear", "shift_active": "ShiftActive",
        "shift_phase": "ShiftPhase", "presel_p1": "PreselectedGearP1", "presel_p2": "PreselectedGearP2",
        "drive_mode": "DriveMode", "shift_type": "ShiftType", "fault_engine": "FaultEngineData",
        "fault_vehicle": "FaultVehicleSpeed", "fault_shafts": "FaultShaftSpeeds",
        "fault_actuator": "FaultActuatorFeedback", "fault_lever": "FaultLever",
        "temp_warning": "FaultClutchTempWarning", "temp_critical": "FaultClutchTempCritical",
        "limp_home": "LimpHome", "refused": "RequestRefused", "refuse_reason": "RefuseReason",
        "temp_c1": "ClutchTempEstC1", "temp_c2": "ClutchTempEstC2"}),
    "TCM_SimAck": ("pack_sim_ack", SimAck, {"tick": "SimTickAck"}),
}
READ = {
    "HIL_ActuatorFeedback": ("unpack_act_fb", ActFb, {
        "sync_p1": "SyncEngagedP1", "sync_p2": "SyncEngagedP2", "force_c1": "ClutchForceC1Actual",
        "force_c2": "ClutchForceC2Actual", "temp_c1": "ClutchTempC1", "temp_c2": "ClutchTempC2"}),
    "HIL_ShaftSpeeds": ("unpack_shafts", Shafts, {
        "in1_rpm": "InputShaft1Speed", "in2_rpm": "InputShaft2Speed", "out_rpm": "OutputShaftSpeed"}),
    "ECM_EngineData": ("unpack_engine", Engine, {
        "running": "EngineRunning", "idle": "IdleActive", "intervention": "TorqueInterventionActive",
        "speed_rpm": "EngineSpeed", "torque_nm": "EngineTorqueActual", "demand_nm": "EngineTorqueDriverDemand",
        "app_pct": "AccelPedalPosition"}),
    "ABS_VehicleData": ("unpack_vehicle", Vehicle, {
        "brake_pressed": "BrakePedalPressed", "speed_kmh": "VehicleSpeed", "brake_pct": "BrakePedalPosition",
        "steering_deg": "SteeringWheelAngle", "accel": "VehicleAccelLong"}),
    "GSM_Lever": ("unpack_lever", Lever, {"position": "LeverPosition", "tip_up": "TipUp", "tip_down": "TipDown"}),
    "HIL_SimClock": ("unpack_sim_clock", SimClock, {"mode": "SimClockMode", "tick": "SimTick"}),
}


def random_values(msg, rng: random.Random) -> dict[str, float]:
    """A value on the raw grid within the DBC range of every non-E2E signal of ``msg``."""
    out = {}
    for s in msg.signals:
        if s.name.endswith(("_CRC", "_Counter")):
            continue
        lo, hi = s.minimum, s.maximum
        raw = rng.randint(round((lo - s.offset) / s.scale), round((hi - s.offset) / s.scale))
        v = raw * s.scale + s.offset
        out[s.name] = int(v) if s.scale == 1 and s.offset == 0 else v
    return out


@pytest.fixture(scope="module")
def lib(build):
    r = build["lib_run"]
    assert r.returncode == 0, r.stderr
    so = ctypes.CDLL(str(build["lib"]))
    so.crc8.restype = ctypes.c_uint8
    so.crc8.argtypes = [ctypes.c_char_p, ctypes.c_int]
    so.frame_crc.restype = ctypes.c_uint8
    so.frame_crc.argtypes = [ctypes.c_uint32, ctypes.c_char_p]
    for fn, cls, _ in SENT.values():
        getattr(so, fn).argtypes = [ctypes.POINTER(cls), ctypes.c_uint, ctypes.c_char_p]
        getattr(so, fn).restype = None
    for fn, cls, _ in READ.values():
        getattr(so, fn).argtypes = [ctypes.c_char_p, ctypes.POINTER(cls)]
        getattr(so, fn).restype = ctypes.c_int
    so.rx_check.argtypes = [ctypes.POINTER(Rx), ctypes.c_uint32, ctypes.c_char_p, ctypes.c_int]
    so.rx_check.restype = ctypes.c_int
    return so


# ---- (a) build -----------------------------------------------------------------------------
@needs_cc
def test_builds_warnings_clean_as_program_and_library(build):
    for key in ("exe_run", "lib_run"):
        r = build[key]
        assert r.returncode == 0, r.stderr
        assert r.stderr.strip() == "", f"{' '.join(CFLAGS)} warns:\n{r.stderr}"
    assert os.access(build["exe"], os.X_OK)
    # the whole command line is the interface: anything else is a usage error
    r = subprocess.run([str(build["exe"])], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2 and "usage" in r.stderr


# ---- (b) codec against the DBC and ours ------------------------------------------------------
@needs_cc
def test_crc8_check_value_and_frame_crc_match_ours(lib):
    assert lib.crc8(b"123456789", 9) == 0x4B                     # CRC-8/SAE-J1850 check value
    rng = random.Random(7)
    for fid in (0x080, 0x090, 0x0A0, 0x0B0, 0x100, 0x120, 0x140, 0x1A0, 0x300, 0x6F0, 0x6F1, 0x7FF):
        for _ in range(20):
            data = bytes(rng.randrange(256) for _ in range(8))
            assert lib.frame_crc(fid, data) == frame_crc(fid, data), (hex(fid), data.hex())


@needs_cc
@pytest.mark.parametrize("name", sorted(SENT))
def test_frames_it_packs_are_ours_byte_for_byte_and_decode_to_the_values(lib, name):
    db = load_database()
    ctdb = cantools.database.load_file(str(DBC_FILE))
    msg = db.get_message_by_name(name)
    fn, cls, fields = SENT[name]
    enc, rx = Encoder(db), Receiver(db, messages=[name])
    rng = random.Random(name)
    for i in range(40):                              # 40 frames: the counter wraps twice
        values = random_values(msg, rng)
        c = cls(**{f: values[s] for f, s in fields.items()})
        buf = ctypes.create_string_buffer(8)
        getattr(lib, fn)(ctypes.byref(c), i & 0x0F, buf)
        data = buf.raw
        ours = enc.encode(name, values, i * 0.01)
        assert data == bytes(ours.data), (name, i, values, data.hex(), bytes(ours.data).hex())
        frame = type(ours)(arbitration_id=msg.frame_id, is_extended_id=False, dlc=8, data=data)
        assert rx.feed(frame, i * 0.01) == name, rx.errors
        got = rx.value(name, i * 0.01)
        dec = ctdb.decode_message(msg.frame_id, data, decode_choices=False)
        for s, v in values.items():
            assert got[s] == pytest.approx(v, abs=1e-6) and dec[s] == pytest.approx(v, abs=1e-6), (name, s)
    # values beyond the DBC range are held at its limits, as our Encoder does
    if name == "TCM_ClutchCmd":
        buf = ctypes.create_string_buffer(8)
        lib.pack_clutch_cmd(ctypes.byref(ClutchCmd(force_c1=9000.0, force_c2=-5.0)), 0, buf)
        dec = ctdb.decode_message(msg.frame_id, buf.raw)
        assert dec["ClutchForceC1Setpoint"] == 8000 and dec["ClutchForceC2Setpoint"] == 0


@needs_cc
@pytest.mark.parametrize("name", sorted(READ))
def test_it_unpacks_the_frames_our_encoder_makes(lib, name):
    db = load_database()
    msg = db.get_message_by_name(name)
    fn, cls, fields = READ[name]
    enc = Encoder(db)
    rng = random.Random(name)
    for i in range(40):
        values = random_values(msg, rng)
        data = bytes(enc.encode(name, values, i * 0.01).data)
        out = cls()
        assert getattr(lib, fn)(data, ctypes.byref(out)) == 1, (name, values)
        for f, s in fields.items():
            assert getattr(out, f) == pytest.approx(values[s], abs=1e-6), (name, s, values[s], getattr(out, f))
    # a raw value above the DBC's maximum is out of range: the frame is not used
    if name == "ECM_EngineData":
        data = bytearray(enc.encode(name, {"EngineSpeed": 800.0}, 0.0).data)
        data[2] = data[3] = 0xFF                                # EngineSpeed raw 65535 = 16383.75 rpm > 16000
        assert lib.unpack_engine(bytes(data), ctypes.byref(Engine())) == 0


@needs_cc
def test_receive_checks_drop_bad_dlc_crc_and_counter_and_apply_the_e2e_window(lib):
    enc = Encoder()
    frames = [bytes(enc.encode("ECM_EngineData", {"EngineSpeed": 1000.0 + i}, 0.0).data) for i in range(40)]
    s = Rx()
    ok = lambda d, dlc=8: lib.rx_check(ctypes.byref(s), 0x100, d, dlc)    # noqa: E731
    assert ok(frames[0]) and ok(frames[1])
    assert not ok(frames[2], 7) and s.dlc_errors == 1               # DLC 7
    bad = bytearray(frames[2]); bad[0] ^= 0x01
    assert not ok(bytes(bad)) and s.crc_errors == 1                 # CRC
    assert ok(frames[2])
    assert not ok(frames[2]) and s.counter_errors == 1              # counter repeats: the 3rd drop of 10
    assert s.invalid == 1                                           # > 2 of the last 10: invalid
    assert not ok(frames[4]) and s.counter_errors == 2              # counter skips
    for i in range(5, 14):                                           # 9 good frames: still invalid
        assert not ok(frames[i]), i
    assert ok(frames[14]) and s.invalid == 0                         # the 10th good frame in a row
    assert lib.rx_check(ctypes.byref(Rx()), 0x120, frames[20], 8) == 0   # the CRC covers the id


# ---- (c) on vcan0 --------------------------------------------------------------------------
def _socketcan_skip_reason() -> str | None:
    if not os.path.exists(f"/sys/class/net/{IFACE}"):
        return (f"no SocketCAN {IFACE} here (/sys/class/net/{IFACE}); run these with "
                f"`../shared/tools/vcan-run python -m pytest tests/test_c_tcm.py -m socketcan`")
    return None


def _virtual_time_skip_reason() -> str | None:
    r = subprocess.run([PY, "-m", "hil", "plant", "--help"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    return None if "--virtual-time" in r.stdout else "needs dct-hil plant --virtual-time"


SOCKETCAN_SKIP = _socketcan_skip_reason()


def on_vcan0(fn):
    """The SocketCAN lane's marks (tests/test_socketcan.py): run alone, skipped without vcan0."""
    for mark in (pytest.mark.socketcan, pytest.mark.realtime,
                 pytest.mark.skipif(SOCKETCAN_SKIP is not None, reason=SOCKETCAN_SKIP or "")):
        fn = mark(fn)
    return fn

#: case1 up to 15 s: 0-100 km/h takes ~12.3 s with this TCM, the 3-4 upshift is at ~10 s
CASE1_15S = textwrap.dedent("""
    name = "case1_15s"
    description = "case1 (launch at 80 % pedal) up to 15 s: past 100 km/h and the 3-4 upshift"
    duration_s = 15.0
    app_pct = [[0.0, 0.0], [0.5, 80.0]]
    grade_rad = [[0.0, 0.0]]
    brake_pct = [[0.0, 0.0]]
    lever = [[0.0, "D"]]
""")
#: a drive off at 40 %, then the shaft speeds lost for good
LOST_SHAFTS = textwrap.dedent("""
    name = "c_tcm_lost_shafts"
    duration_s = 5.0
    app_pct = [[0.0, 0.0], [0.5, 40.0]]
    lever = [[0.0, "D"]]

    [[faults]]
    message = "HIL_ShaftSpeeds"
    kind = "drop"
    start_s = 3.0
""")


def _env() -> dict:
    env = dict(os.environ)
    env.pop("CAN_INTERFACE", None)
    env.pop("CAN_CHANNEL", None)
    return env


def _virtual_run(build, scenario: Path, out: Path) -> tuple[dict, float]:
    assert build["exe_run"].returncode == 0, build["exe_run"].stderr
    t0 = time.monotonic()
    r = subprocess.run([PY, "-m", "hil", "run", str(scenario), "--virtual-time", "--interface", "socketcan",
                        "--channel", IFACE, "--tcm-command", f"{build['exe']} {IFACE}", "--out", str(out),
                        # a UML guest under load can stall a process for seconds: never go on without the TCM
                        "--tcm-timeout", "30"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT, env=_env())
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads((out / "summary.json").read_text()), wall


def _status(frames) -> list[dict]:
    st = load_database().get_message_by_name("TCM_Status")
    idx = np.nonzero(frames.can_id == st.frame_id)[0]
    return [dict(st.decode(bytes(frames.data[i, :8]), decode_choices=False), t=float(frames.t[i])) for i in idx]


@on_vcan0
def test_case1_in_virtual_time_reaches_100_kmh_shifts_1_2_3_4_and_repeats_byte_for_byte(build, tmp_path):
    if (reason := SOCKETCAN_SKIP or _virtual_time_skip_reason()):
        pytest.skip(reason)
    scn = tmp_path / "case1_15s.toml"
    scn.write_text(CASE1_15S)
    (s1, wall1), (s2, wall2) = (_virtual_run(build, scn, tmp_path / run) for run in ("a", "b"))
    print(f"case1_15s in virtual time, C TCM on {IFACE}: {wall1:.1f} s and {wall2:.1f} s of wall; "
          f"0-100 km/h {s1['time_0_100_kmh_s']} s, v_max {s1['v_max_kmh']} km/h, shifts "
          + ", ".join(f"{x['from_gear']}-{x['to_gear']} at {x['t_start_s']} s ({x['duration_s']} s)" for x in s1["shifts"]))
    vt = s1["virtual_time"]
    assert vt["ticks"] >= 1500 and vt["acks_missed"] == [] and vt["tcm_absent_ticks"] == 0, vt
    assert vt["tcm_process"]["rc"] == 0, vt
    assert s1["frames"]["errors"] == 0, s1["frames"]                  # the plant accepted every frame it sent
    assert s1["time_0_100_kmh_s"] is not None and s1["time_0_100_kmh_s"] < 15.0 and s1["v_max_kmh"] >= 100.0
    assert not s1["stalled"]
    assert [(x["from_gear"], x["to_gear"]) for x in s1["shifts"]][:3] == [(1, 2), (2, 3), (3, 4)], s1["shifts"]
    assert all(x["kind"] == "power_on_upshift" and x["duration_s"] < 1.0 for x in s1["shifts"]), s1["shifts"]
    assert s1["launches"][0]["gear"] == 1 and s1["launches"][0]["v_start_kmh"] == 0.0
    # what it reported on TCM_Status: no limp-home, the shift phases in order, target gear in a shift
    st = _status(read_frames(tmp_path / "a" / "can.log"))
    assert st and not any(x["LimpHome"] for x in st)
    phases = [x["ShiftPhase"] for x in st]
    assert 5 in phases and {1, 2, 3, 4} <= set(phases)
    assert all(x["TargetGear"] == x["CurrentGear"] + 1 for x in st if x["ShiftActive"])
    for name in ("can.log", "trace.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name



@on_vcan0
def test_lost_shaft_speeds_in_virtual_time_limp_home_with_both_clutches_open(build, tmp_path):
    if (reason := SOCKETCAN_SKIP or _virtual_time_skip_reason()):
        pytest.skip(reason)
    scn = tmp_path / "lost.toml"
    scn.write_text(LOST_SHAFTS)
    s, _ = _virtual_run(build, scn, tmp_path / "out")
    frames = read_frames(tmp_path / "out" / "can.log")
    st = _status(frames)
    before = [x for x in st if x["t"] < 3.0]
    assert before and not any(x["LimpHome"] for x in before)
    limp = [x for x in st if x["LimpHome"]]
    # the last shaft-speed frame is tick 299's; the third cycle without one (302) goes limp-home
    assert limp and 3.0 < limp[0]["t"] <= 3.04, limp[:1]
    assert limp[0]["FaultShaftSpeeds"] == 1 and limp[0]["DriveMode"] == 6
    assert all(x["LimpHome"] for x in st if x["t"] >= limp[0]["t"])
    cmd = load_database().get_message_by_name("TCM_ClutchCmd")
    after = [cmd.decode(bytes(frames.data[i, :8])) for i in np.nonzero(frames.can_id == cmd.frame_id)[0]
             if frames.t[i] >= limp[0]["t"]]
    assert after and all(c["ClutchForceC1Setpoint"] == 0 and c["ClutchForceC2Setpoint"] == 0 for c in after)



@pytest.mark.slow
@on_vcan0
def test_real_time_on_its_own_timer_drives_off_and_stops_by_itself(build, tmp_path):
    """(Slow: under UML it mostly measures the machine; the lane judges the C TCM in virtual time.)
    Real time, our plant beside it: the C TCM ticks on its timerfd, the plant hears it and
    drives; once the plant is gone the TCM exits 0 by itself within ~2 s. Under User-mode Linux
    real time is not kept (one CPU, slow system calls): how it drove is judged loosely."""
    if SOCKETCAN_SKIP:
        pytest.skip(SOCKETCAN_SKIP)
    assert build["exe_run"].returncode == 0, build["exe_run"].stderr
    scn = tmp_path / "short.toml"
    scn.write_text(textwrap.dedent("""
        name = "c_tcm_short"
        duration_s = 6.0
        app_pct = [[0.0, 0.0], [0.5, 80.0]]
        lever = [[0.0, "D"]]
    """))
    err = open(tmp_path / "c_tcm.err", "w")
    tcm = subprocess.Popen([str(build["exe"]), IFACE], stdin=subprocess.DEVNULL, stdout=err, stderr=err)
    try:
        r = subprocess.run([PY, "-m", "hil", "plant", "--scenario", str(scn), "--interface", "socketcan",
                            "--channel", IFACE, "--out", str(tmp_path / "out"), "--status-interval", "0",
                            "--wait-timeout", "60"], capture_output=True, text=True, timeout=300, cwd=ROOT,
                           env=_env())
        t_end = time.monotonic()
        rc = tcm.wait(timeout=30)
        stopped_after = time.monotonic() - t_end
    finally:
        if tcm.poll() is None:
            tcm.kill()
            tcm.wait()
        err.close()
    log = (tmp_path / "c_tcm.err").read_text()
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert rc == 0 and "plant silent for 2 s" in log, log
    assert stopped_after < 15.0, stopped_after          # the plant writes its results first (~1 s)
    assert "cycles (real time)" in log, log                           # never heard HIL_SimClock
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    drove = bool(s["launches"]) and s["launches"][0]["gear"] == 1 and s["v_max_kmh"] > 20.0
    if not drove and "lost:" in log:
        # a cycle without the plant's frames 3 times in a row: the machine stalled a process beyond
        # the 30 ms timeout (User-mode Linux under load), a test of the machine, not of the TCM
        pytest.skip(f"ran on its timer and stopped by itself; the drive not judged: this machine could not keep "
                    f"real time (load {os.getloadavg()[0]:.1f}), the TCM lost its inputs: "
                    + "; ".join(line for line in log.splitlines() if "lost:" in line)[:500])
    assert drove, (s["launches"], s["v_max_kmh"], log)

