"""Fault injection at the bus boundary (hil.rig.faults): every kind at the frame level, checked with
the receivers' own E2E checks (dbc.Receiver) and cantools, the scenario parser's errors, and closed
loops through the lockstep runner."""
from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from dbc import Encoder, Receiver, frame_crc, load_database
from hil.rig.faults import FLOOD_FRAMES_PER_S_AT_100, KINDS, Fault, FaultError, parse_faults
from hil.rig.injector import FaultInjector
from hil.cli import main
from hil.testing.summary import format_frames_line, run_summary
from hil.testing.metrics import shift_events
from hil.testing.production_metrics import fault_class, fault_reactions
from hil.rig.runner import TICK_S, run_lockstep
from hil.rig.scenario import ScenarioError, parse_scenario

DB = load_database()
ECM = DB.get_message_by_name("ECM_EngineData")
ABS = DB.get_message_by_name("ABS_VehicleData")
PLANT_TX = ("ECM_EngineData", "ABS_VehicleData", "HIL_ShaftSpeeds")


def plant_frames(enc: Encoder, k: int) -> list:
    """One tick of plant-side frames; the signals ramp with the tick so every frame differs."""
    t = k * TICK_S
    return [enc.encode("ECM_EngineData", {"EngineSpeed": 800.0 + 10 * k, "EngineTorqueActual": 50.0,
                                          "AccelPedalPosition": 40.0, "EngineRunning": 1}, t),
            enc.encode("ABS_VehicleData", {"VehicleSpeed": 0.5 * k, "SteeringWheelAngle": -12.5}, t),
            enc.encode("HIL_ShaftSpeeds", {"InputShaft1Speed": 700.0 + k, "OutputShaftSpeed": -3.0}, t)]


def drive(faults, ticks=200, messages=PLANT_TX):
    """Plant frames for ``ticks`` ticks through an injector into a receiver.

    Returns (injector, receiver, arrivals: list of (tick time, frame) as the receiver got them)."""
    enc = Encoder()
    inj = FaultInjector(faults)
    rx = Receiver(messages=messages)
    arrivals = []
    for k in range(ticks):
        now = k * TICK_S
        for m in inj.apply(plant_frames(enc, k), now):
            rx.feed(m, now)
            arrivals.append((now, m))
    return inj, rx, arrivals


def of(arrivals, frame_id):
    return [(t, m) for t, m in arrivals if m.arbitration_id == frame_id]


def crc_ok(m) -> bool:
    return len(m.data) == 8 and m.data[0] == frame_crc(m.arbitration_id, bytes(m.data))


# ---- the existing kinds ------------------------------------------------------------------------

def test_drop_window_events_and_summary():
    inj, rx, arr = drive([Fault(message="ECM_EngineData", kind="drop", start_s=0.5, end_s=0.8)])
    ecm = of(arr, ECM.frame_id)
    assert len(ecm) == 200 - 30
    assert not any(0.5 - 1e-9 <= t < 0.8 - 1e-9 for t, _ in ecm)
    assert len(of(arr, ABS.frame_id)) == 200                    # other messages untouched
    assert [(e.t_s, e.what, e.message, e.kind) for e in inj.events] == [
        (pytest.approx(0.5), "begin", "ECM_EngineData", "drop"), (pytest.approx(0.8), "end", "ECM_EngineData", "drop")]
    (s,) = inj.summary()
    assert s["frames_dropped"] == s["frames_affected"] == 30 and s["first_affected_s"] == pytest.approx(0.5)
    assert s["end_s"] == 0.8 and s["kind"] == "drop" and s["signal"] is None
    assert inj.frames_dropped == 30 and inj.frames_altered == 0
    assert rx.status("ECM_EngineData", 2.0).timeouts == 1


def test_freeze_counter_and_bad_checksum_are_caught_by_the_receiver():
    inj, rx, arr = drive([Fault(message="ECM_EngineData", kind="freeze_counter", start_s=0.5, end_s=1.0),
                          Fault(message="ABS_VehicleData", kind="bad_checksum", start_s=0.5, end_s=1.0)])
    st_ecm, st_abs = rx.status("ECM_EngineData", 2.0), rx.status("ABS_VehicleData", 2.0)
    # the first frame of the fault passes, 49 repeat; after the end the sender's next frame jumps (over
    # the frozen value, over the 50 bad-CRC frames) and is rejected too: both messages are E2E-invalid
    # by then (3rd error), and for an E2E-invalid message a jump is no sender restart (before the E2E
    # state machine it was accepted as one, the message being timed out)
    assert st_ecm.checksum_errors == 0 and st_ecm.counter_errors == 49 + 1
    assert st_abs.checksum_errors == 50 and st_abs.counter_errors == 1
    for st in (st_ecm, st_abs):                                          # lost, then back after the recovery
        assert st.e2e_invalidations == 1 and not st.e2e_invalid and st.timeouts == 0
    assert all(crc_ok(m) for _, m in of(arr, ECM.frame_id))
    assert [s["frames_altered"] for s in inj.summary()] == [50, 50]


# ---- counters, DLC ---------------------------------------------------------------------------------

def test_skip_counter_steps_by_two_with_good_crc_and_receiver_reports_jumps():
    inj, rx, arr = drive([Fault(message="ECM_EngineData", kind="skip_counter", start_s=0.5, end_s=1.0)])
    ecm = [m for t, m in of(arr, ECM.frame_id) if 0.5 - 1e-9 <= t < 1.0 - 1e-9]
    counters = [m.data[1] & 0x0F for m in ecm]
    assert all((b - a) & 0x0F == 2 for a, b in zip(counters, counters[1:]))
    assert all(crc_ok(m) for m in ecm)
    # the first skipped frame jumps by 2 from the last healthy one
    before = next(m for t, m in reversed(of(arr, ECM.frame_id)) if t < 0.5 - 1e-9)
    assert (counters[0] - (before.data[1] & 0x0F)) & 0x0F == 2
    errs = rx.errors
    assert errs["counter_jump"] > 0 and errs["checksum"] == 0 and errs["counter_repeat"] == 0
    assert inj.summary()[0]["frames_altered"] == 50


@pytest.mark.parametrize("dlc", [0, 4, 7])
def test_wrong_dlc_truncates_and_receiver_counts_dlc_errors(dlc):
    inj, rx, arr = drive([Fault(message="ABS_VehicleData", kind="wrong_dlc", start_s=0.2, end_s=0.4, dlc=dlc)])
    bad = [m for _, m in of(arr, ABS.frame_id) if m.dlc != 8]
    assert len(bad) == 20 and all(m.dlc == dlc and len(m.data) == dlc for m in bad)
    assert rx.status("ABS_VehicleData", 2.0).dlc_errors == 20
    assert rx.status("ECM_EngineData", 2.0).errors_total == 0


def test_wrong_dlc_default_is_4():
    f = Fault(message="ABS_VehicleData", kind="wrong_dlc", start_s=0.0)
    assert f.dlc == 4
    _, rx, _ = drive([f], ticks=10)
    assert rx.errors["wrong_dlc"] == 10


# ---- signal values -----------------------------------------------------------------------------------

def test_stuck_at_decodes_to_the_value_with_valid_crc_and_counter():
    inj, rx, arr = drive([Fault(message="ECM_EngineData", kind="stuck_at", start_s=0.5, end_s=1.5,
                                signal="EngineSpeed", value=3000.0)])
    assert rx.errors_total == 0                                   # only the value is wrong
    for t, m in of(arr, ECM.frame_id):
        d = ECM.decode(m.data, decode_choices=False)
        k = round(t / TICK_S)
        assert d["EngineSpeed"] == (3000.0 if 0.5 - 1e-9 <= t < 1.5 - 1e-9 else 800.0 + 10 * k)
        assert d["EngineTorqueActual"] == 50.0 and d["AccelPedalPosition"] == 40.0 and d["EngineRunning"] == 1
        assert crc_ok(m) and (m.data[1] & 0x0F) == k % 16       # the sender's own counter
    assert rx.status("ECM_EngineData", 2.0).accepted == 200
    assert inj.summary()[0]["frames_altered"] == 100


def test_stuck_at_signed_signal_and_value_table_name():
    enc = Encoder()
    inj = FaultInjector([Fault(message="HIL_ShaftSpeeds", kind="stuck_at", start_s=0.0,
                               signal="OutputShaftSpeed", value=-1234.5),
                         Fault(message="GSM_Lever", kind="stuck_at", start_s=0.0, signal="LeverPosition", value="R")])
    rx = Receiver(messages=("HIL_ShaftSpeeds", "GSM_Lever"))
    for k in range(5):
        frames = plant_frames(enc, k) + [enc.encode("GSM_Lever", {"LeverPosition": 3}, k * TICK_S)]
        for m in inj.apply(frames, k * TICK_S):
            rx.feed(m, k * TICK_S)
    assert rx.errors_total == 0
    assert rx.get("HIL_ShaftSpeeds", "OutputShaftSpeed", 0.04) == -1234.5
    assert rx.get("HIL_ShaftSpeeds", "InputShaft1Speed", 0.04) == 704.0
    assert rx.get("GSM_Lever", "LeverPosition", 0.04) == 1


def test_freeze_value_keeps_the_first_value_and_releases_after_the_end():
    inj, rx, arr = drive([Fault(message="ABS_VehicleData", kind="freeze_value", start_s=0.3, end_s=0.6,
                                signal="VehicleSpeed")])
    assert rx.errors_total == 0
    speeds = [(t, ABS.decode(m.data)["VehicleSpeed"]) for t, m in of(arr, ABS.frame_id)]
    inside = {v for t, v in speeds if 0.3 - 1e-9 <= t < 0.6 - 1e-9}
    assert len(inside) == 1 and inside.pop() == pytest.approx(15.0)    # 0.5 km/h x tick 30
    assert speeds[60][1] == pytest.approx(30.0) and speeds[29][1] == pytest.approx(14.5)
    steer = {ABS.decode(m.data)["SteeringWheelAngle"] for _, m in of(arr, ABS.frame_id)}
    assert steer == {-12.5}
    # a second freeze later takes the value of its own start
    inj2, _, arr2 = drive([Fault(message="ABS_VehicleData", kind="freeze_value", start_s=0.3, end_s=0.4,
                                 signal="VehicleSpeed"),
                           Fault(message="ABS_VehicleData", kind="freeze_value", start_s=1.0, end_s=1.1,
                                 signal="VehicleSpeed")])
    v = {round(t, 2): ABS.decode(m.data)["VehicleSpeed"] for t, m in of(arr2, ABS.frame_id)}
    assert v[0.39] == pytest.approx(15.0) and v[1.09] == pytest.approx(50.0)


# ---- timing ----------------------------------------------------------------------------------------------

def test_delay_shifts_arrival_keeps_order_and_stamps_release_time():
    inj, rx, arr = drive([Fault(message="ABS_VehicleData", kind="delay", start_s=0.5, end_s=1.0, delay_s=0.03)])
    abs_ = of(arr, ABS.frame_id)
    speeds = [ABS.decode(m.data)["VehicleSpeed"] for _, m in abs_]
    assert speeds == sorted(speeds) and len(speeds) == 200       # all arrive, in order
    assert rx.errors_total == 0                                   # order kept: no counter errors
    sent_at = {round(ABS.decode(m.data)["VehicleSpeed"] / 0.5): t for t, m in abs_}
    for k in range(50, 100):                                      # held inside the fault: +30 ms
        assert sent_at[k] == pytest.approx(k * TICK_S + 0.03)
    assert all(m.timestamp == pytest.approx(t) for t, m in abs_)   # timestamp = when it went out
    # after the end the 3 frames sent meanwhile queue behind the backlog and go with it
    assert [sent_at[k] for k in (100, 101, 102)] == [pytest.approx(1.02)] * 3
    assert sent_at[103] == pytest.approx(1.03)
    (s,) = inj.summary()
    assert s["frames_delayed"] == 52 and s["first_affected_s"] == pytest.approx(0.5)


def test_delay_rounds_up_to_the_tick():
    _, _, arr = drive([Fault(message="ABS_VehicleData", kind="delay", start_s=0.0, delay_s=0.025)], ticks=20)
    first = of(arr, ABS.frame_id)[0]
    assert first[0] == pytest.approx(0.03) and ABS.decode(first[1].data)["VehicleSpeed"] == 0.0


def _jitter_run(seed, ticks=300):
    inj, rx, arr = drive([Fault(message="ECM_EngineData", kind="jitter", start_s=0.0, jitter_s=0.035, seed=seed)],
                         ticks=ticks)
    return inj, rx, [(round(t, 6), m.arbitration_id, bytes(m.data), m.timestamp) for t, m in arr]


def test_jitter_is_seeded_and_keeps_per_id_order():
    inj, rx, a = _jitter_run(0)
    _, _, b = _jitter_run(0)
    _, _, c = _jitter_run(1)
    assert a == b                                                 # byte-identical, same seed
    assert a != c
    ecm = [x for x in a if x[1] == ECM.frame_id]
    speeds = [ECM.decode(x[2])["EngineSpeed"] for x in ecm]
    assert speeds == sorted(speeds)                               # never reordered
    counters = [x[2][1] & 0x0F for x in ecm]
    assert all((q - p) & 0x0F == 1 for p, q in zip(counters, counters[1:]))
    assert rx.status("ECM_EngineData", 3.0).counter_errors == 0
    lateness = [t - k * TICK_S for k, (t, *_rest) in enumerate(ecm)]
    assert max(lateness) <= 0.04 + 1e-9 and len({round(x, 3) for x in lateness}) >= 3   # it really varies
    assert Fault(message="ECM_EngineData", kind="jitter", start_s=0.0, jitter_s=0.01).seed == 0
    assert inj.summary()[0]["frames_delayed"] > 200


def test_burst_loss_drops_the_first_frames_of_every_period():
    inj, rx, arr = drive([Fault(message="ECM_EngineData", kind="burst_loss", start_s=0.25, end_s=1.75,
                                burst_frames=3, period_s=0.5)])
    lost = sorted(set(range(200)) - {round(t / TICK_S) for t, _ in of(arr, ECM.frame_id)})
    assert lost == [25, 26, 27, 75, 76, 77, 125, 126, 127]
    (s,) = inj.summary()
    assert s["frames_dropped"] == 9 and s["first_affected_s"] == pytest.approx(0.25)
    assert rx.status("ECM_EngineData", 2.0).errors_total == 0   # a gap, not a bad frame


def test_held_frames_go_back_with_their_own_sender():
    """The real-time runner with a TCM in another process applies the faults to the TCM's frames on
    arrival and then to the plant's frames, at the same time: a held TCM frame must come back with
    the TCM's frames, never with the plant's (the plant's bus would not deliver it to the plant)."""
    enc_tcm, enc_plant = Encoder(), Encoder()
    inj = FaultInjector([Fault(message="TCM_ClutchCmd", kind="delay", start_s=0.0, delay_s=0.02)])
    back_with_plant = []
    got = []
    for k in range(20):
        now = k * TICK_S
        tcm = [enc_tcm.encode(n, {}, now) for n in ("TCM_ClutchCmd", "TCM_TorqueRequest", "TCM_Status")]
        got += [(now, m) for m in inj.apply(tcm, now) if m.arbitration_id == 0x080]
        back_with_plant += [m for m in inj.apply(plant_frames(enc_plant, k), now) if m.arbitration_id == 0x080]
    assert not back_with_plant
    assert [round(t, 3) for t, _ in got] == [round(0.02 + k * TICK_S, 3) for k in range(18)]


# ---- unknown-id flood ------------------------------------------------------------------------------

def test_flood_rate_unknown_ids_counted_good_frames_kept():
    inj, rx, arr = drive([Fault(kind="unknown_id_flood", start_s=0.5, end_s=1.5, load_pct=30)])
    flood = [(t, m) for t, m in arr if m.arbitration_id == 0x7F0]
    rate = 0.30 * FLOOD_FRAMES_PER_S_AT_100
    assert rate == pytest.approx(1200.0)                          # 500 kbit/s / 125 bits x 30 %
    # by time t after the start floor(rate * t) frames are out; the last active tick is at 1.49
    assert len(flood) == math.floor(rate * 0.99 + 1e-6) == 1188
    per_tick = {}
    for t, _ in flood:
        per_tick[round(t, 2)] = per_tick.get(round(t, 2), 0) + 1
    assert set(per_tick.values()) == {12}                         # spread evenly over the ticks
    assert min(per_tick) == pytest.approx(0.51) and max(per_tick) == pytest.approx(1.49)
    assert all(m.dlc == 8 and not m.is_extended_id for _, m in flood)
    assert rx.errors["unknown_id"] == len(flood) and rx.errors_total == len(flood)
    assert rx.accepted == 3 * 200                                 # no good frame lost
    (s,) = inj.summary()
    assert s["message"] == "0x7F0" and s["frames_added"] == len(flood) and s["first_affected_s"] == pytest.approx(0.51)


def test_flood_rides_with_the_rig_not_with_the_tcm():
    enc = Encoder()
    inj = FaultInjector([Fault(kind="unknown_id_flood", start_s=0.0, load_pct=10, frame_id=0x6FF)])
    tcm_out = plant_out = 0
    for k in range(101):
        now = k * TICK_S
        plant_out += sum(m.arbitration_id == 0x6FF for m in inj.apply(plant_frames(enc, k), now))
        tcm = [enc.encode(n, {}, now) for n in ("TCM_ClutchCmd", "TCM_Status")]
        tcm_out += sum(m.arbitration_id == 0x6FF for m in inj.apply(tcm, now))
    assert tcm_out == 0 and plant_out == 400
    # with a message it rides with that message's frames: here the TCM's, so the plant hears it
    inj = FaultInjector([Fault(kind="unknown_id_flood", start_s=0.0, load_pct=10, message="TCM_Status")])
    assert not [m for m in inj.apply(plant_frames(enc, 0), 0.5) if m.arbitration_id == 0x7F0]
    assert len([m for m in inj.apply([enc.encode("TCM_Status", {}, 0.5)], 0.5) if m.arbitration_id == 0x7F0]) == 200


def test_faults_stack_in_order():
    """stuck_at then delay: the delayed frames carry the stuck value, still with a good CRC."""
    _, rx, arr = drive([Fault(message="ECM_EngineData", kind="stuck_at", start_s=0.0, signal="EngineSpeed", value=1500),
                        Fault(message="ECM_EngineData", kind="delay", start_s=0.0, delay_s=0.05)], ticks=30)
    ecm = of(arr, ECM.frame_id)
    assert ecm[0][0] == pytest.approx(0.05) and rx.errors_total == 0
    assert {ECM.decode(m.data)["EngineSpeed"] for _, m in ecm} == {1500.0}


def test_events_pickle_with_their_summary():
    inj, _, _ = drive([Fault(message="ECM_EngineData", kind="drop", start_s=0.1, end_s=0.2)], ticks=40)
    back = pickle.loads(pickle.dumps(inj.events))
    assert list(back) == list(inj.events) and back.summary() == inj.summary()


# ---- Python API and scenario parsing ---------------------------------------------------------------------

def test_python_api_matches_toml_and_keeps_defaults():
    f = Fault(message="ECM_EngineData", kind="delay", start_s=1, delay_s=0.02)
    assert f.end_s == math.inf and f.start_s == 1.0 and isinstance(f.start_s, float)
    assert parse_faults([{"message": "ECM_EngineData", "kind": "delay", "start_s": 1, "delay_s": 0.02}], "x") == [f]
    assert Fault("ECM_EngineData", "drop", 12.0) == Fault(message="ECM_EngineData", kind="drop", start_s=12.0)
    flood = Fault(kind="unknown_id_flood", start_s=0.0, load_pct=5, frame_id="0x7A0")
    assert flood.frame_id == 0x7A0 and flood.message is None
    assert set(KINDS) >= {"drop", "freeze_counter", "bad_checksum", "delay", "jitter", "burst_loss",
                          "freeze_value", "stuck_at", "skip_counter", "wrong_dlc", "unknown_id_flood"}
    with pytest.raises(FaultError, match="delay_s: missing"):
        Fault(message="ECM_EngineData", kind="delay", start_s=0.0)
    with pytest.raises(FaultError, match="dlc: is not a parameter of drop"):
        Fault(message="ECM_EngineData", kind="drop", start_s=0.0, dlc=3)
    with pytest.raises(TypeError):
        Fault(message="ECM_EngineData", kind="drop", start_s=0.0, colour="red")


BAD = [
    ({"message": "ECM_EngineData", "kind": "stuck_at", "signal": "Nope", "value": 1}, "signal", "has no signal 'Nope'"),
    ({"message": "ECM_EngineData", "kind": "stuck_at", "signal": "EngData_Counter", "value": 1}, "signal",
     "counter and CRC have their own kinds"),
    ({"message": "ECM_EngineData", "kind": "stuck_at", "signal": "EngineSpeed", "value": 20000}, "value",
     r"outside the range of ECM_EngineData.EngineSpeed: \[0, 16000\] rpm"),
    ({"message": "ECM_EngineData", "kind": "stuck_at", "signal": "EngineSpeed"}, "value", "missing"),
    ({"message": "ECM_EngineData", "kind": "freeze_value"}, "signal", "missing"),
    ({"message": "ECM_EngineData", "kind": "delay"}, "delay_s", "missing: delay needs delay_s"),
    ({"message": "ECM_EngineData", "kind": "delay", "delay_s": -0.1}, "delay_s", "positive"),
    ({"message": "ECM_EngineData", "kind": "jitter", "jitter_s": 0.01, "seed": 1.5}, "seed", "integer"),
    ({"message": "ECM_EngineData", "kind": "burst_loss", "period_s": 1.0}, "burst_frames", "missing"),
    ({"message": "ECM_EngineData", "kind": "burst_loss", "period_s": 1.0, "burst_frames": 0}, "burst_frames", "positive"),
    ({"message": "ECM_EngineData", "kind": "wrong_dlc", "dlc": 9}, "dlc", r"0\.\.8"),
    ({"message": "ECM_EngineData", "kind": "wrong_dlc", "dlc": 8}, "dlc", "no fault"),
    ({"message": "ECM_EngineData", "kind": "explode"}, "kind", "is not one of drop, freeze_counter"),
    ({"message": "ECM_EngineData", "kind": "drop", "delay_s": 0.1}, "delay_s", "is not a parameter of drop"),
    ({"message": "ECM_EngineData", "kind": "delay", "delay_s": 0.1, "dealy": 1}, "dealy", "unknown key"),
    ({"message": "NoSuchMessage", "kind": "drop"}, "message", "unknown message 'NoSuchMessage'"),
    ({"kind": "drop"}, "message", "missing"),
    ({"kind": "unknown_id_flood", "load_pct": 10, "frame_id": 0x1A0}, "frame_id", "is TCM_Status in the DBC"),
    ({"kind": "unknown_id_flood", "load_pct": 10, "frame_id": 0x800}, "frame_id", "11-bit"),
    ({"kind": "unknown_id_flood", "load_pct": 150}, "load_pct", r"\(0, 100\]"),
    ({"kind": "unknown_id_flood"}, "load_pct", "missing"),
    ({"message": "ECM_EngineData", "kind": "drop", "end_s": 0.5}, "end_s", "after start_s"),
]


@pytest.mark.parametrize("entry,key,text", BAD, ids=[f"{b[1]}-{i}" for i, b in enumerate(BAD)])
def test_parse_errors_name_file_index_and_key(entry, key, text):
    entries = [{"message": "ABS_VehicleData", "kind": "drop", "start_s": 0.0}, {"start_s": 1.0, **entry}]
    with pytest.raises(FaultError, match=rf"^case\.toml: faults\[1\]: {key}: .*{text}"):
        parse_faults(entries, "case.toml")


def test_scenario_text_errors_and_start_required():
    with pytest.raises(ScenarioError, match=r"^my\.toml: faults\[0\]: signal: ECM_EngineData has no signal 'Speed'"):
        parse_scenario('duration_s = 1.0\n[[faults]]\nmessage = "ECM_EngineData"\nkind = "stuck_at"\n'
                       'signal = "Speed"\nvalue = 1.0\nstart_s = 0.0\n', "my.toml")
    with pytest.raises(FaultError, match=r"faults\[0\]: start_s: missing"):
        parse_faults([{"message": "ECM_EngineData", "kind": "drop"}], "x.toml")
    sc = parse_scenario('duration_s = 1.0\n[[faults]]\nkind = "unknown_id_flood"\nload_pct = 30\nstart_s = 0.0\n'
                        'frame_id = 0x7E8\n', "ok.toml")
    assert sc.faults == [Fault(kind="unknown_id_flood", start_s=0.0, load_pct=30.0, frame_id=0x7E8)]


# ---- closed loop ---------------------------------------------------------------------------------------------

DRIVE = """duration_s = 16.0
app_pct = [[0.0, 0.0], [0.5, 80.0]]
lever = [[0.0, "D"]]
"""


@pytest.fixture(scope="module")
def closed():
    cache = {}

    def get(faults_toml=""):
        if faults_toml not in cache:
            cache[faults_toml] = run_lockstep(parse_scenario(DRIVE + faults_toml, "drive.toml"))
        return cache[faults_toml]
    return get


def test_closed_loop_flood_at_30_pct_does_not_change_the_shifts(closed):
    clean = closed()
    flood = closed('[[faults]]\nkind = "unknown_id_flood"\nload_pct = 30\nstart_s = 0.0\n')
    a, b = shift_events(clean.trace), shift_events(flood.trace)
    pairs = [(s["from_gear"], s["to_gear"]) for s in a]
    assert pairs[:3] == [(1, 2), (2, 3), (3, 4)]
    assert [(s["from_gear"], s["to_gear"]) for s in b] == pairs
    assert [s["t_start_s"] for s in b] == pytest.approx([s["t_start_s"] for s in a], abs=0.02)
    (s,) = flood.fault_events.summary()
    assert s["frames_added"] == pytest.approx(1200 * 16.0, abs=2)
    rx = flood.tcm.receiver
    assert rx.errors["unknown_id"] == s["frames_added"] and rx.errors_total == s["frames_added"]   # nothing else
    assert sum(m.arbitration_id == 0x7F0 for m in flood.log) == s["frames_added"]   # in the CAN log too
    assert not flood.plant.powertrain.stalled


def test_closed_loop_stuck_engine_speed_passes_e2e_and_is_counted(closed):
    """A stuck engine-speed sensor behind a healthy ECM: the frames are perfect, so no E2E check can
    see it; the run completes, the summary shows every frame hit, the TCM's receiver holds 2000 rpm.
    (The TCM's plausibility check sees it: tests/test_plausibility.py; here only that it is flagged.)"""
    r = closed('[[faults]]\nmessage = "ECM_EngineData"\nkind = "stuck_at"\nsignal = "EngineSpeed"\n'
               'value = 2000.0\nstart_s = 6.0\n')
    (s,) = r.fault_events.summary()
    assert s["frames_altered"] == s["frames_affected"] == round((16.0 - 6.0) / TICK_S) + 1
    assert s["first_affected_s"] == pytest.approx(6.0) and s["signal"] == "EngineSpeed"
    assert r.tcm.receiver.errors_total == 0
    assert r.tcm.receiver.get("ECM_EngineData", "EngineSpeed", 16.0) == 2000.0
    # flagged by the speed plausibility check (engine vs the locked input shaft), not by E2E
    flagged = r.trace["t_s"][r.trace["fault_engine"] == 1]
    assert flagged.size and 6.0 < flagged[0] <= 6.0 + 0.1 + 0.02
    assert r.trace["t_s"][-1] == pytest.approx(16.0) and not r.plant.powertrain.stalled
    (ev,) = [e for e in r.fault_events if e.what == "begin"]
    assert (ev.t_s, ev.message, ev.kind, ev.signal) == (pytest.approx(6.0), "ECM_EngineData", "stuck_at", "EngineSpeed")


def test_closed_loop_wrong_dlc_engine_data_sends_tcm_to_limp_home(closed):
    r = closed('[[faults]]\nmessage = "ECM_EngineData"\nkind = "wrong_dlc"\ndlc = 6\nstart_s = 6.0\n')
    (f,) = fault_reactions(r.trace, r.fault_events, r.plant.events)
    assert f["kind"] == "wrong_dlc" and f["reaction"] == "limp_home"
    assert f["detected_after_s"] is not None and f["detected_after_s"] <= 0.04 + 1e-9
    assert f["reaction_after_s"] is not None and f["reaction_after_s"] <= 0.1
    assert r.tcm.receiver.status("ECM_EngineData", 16.0).dlc_errors == r.fault_events.summary()[0]["frames_altered"]


# ---- persistent E2E errors: lost, as for a dropped message --------------------------------------------

def test_closed_loop_skip_counter_is_a_lost_message_for_the_tcm(closed):
    """Before the receivers' E2E state machine the 4th jumping frame of every 4 was accepted as a
    sender restart (the message had just timed out): the TCM ran on 25 Hz engine data, no flag. Now
    the 3rd jump makes ECM_EngineData invalid (20 ms): FaultEngineData and limp-home within 40 ms;
    10 good frames after the end it is valid again and the flag goes."""
    r = closed('[[faults]]\nmessage = "ECM_EngineData"\nkind = "skip_counter"\nstart_s = 6.0\nend_s = 7.0\n')
    tr, t = r.trace, r.trace["t_s"]
    (f,) = fault_reactions(tr, r.fault_events, r.plant.events)
    assert f["fault_class"] == "loss" and f["reaction"] == "limp_home" and f["as_expected"]
    assert f["detected_after_s"] is not None and f["detected_after_s"] <= 0.04 + 1e-9
    on = (t >= 6.05) & (t < 7.0)
    assert np.all(tr["fault_engine"][on] == 1) and np.all(tr["limp_home"][on] == 1)
    assert np.all(tr["fault_engine"][(t >= 7.0 + 0.1 + 0.03) & (t < 8.0)] == 0)
    st = r.tcm.receiver.status("ECM_EngineData", 16.0)
    assert st.e2e_invalidations == 1 and not st.e2e_invalid and st.timeouts == 0


def test_closed_loop_skip_counter_on_the_tcm_commands_opens_the_clutches(closed):
    r = closed('[[faults]]\nmessage = "TCM_ClutchCmd"\nkind = "skip_counter"\nstart_s = 6.0\nend_s = 6.5\n')
    (f,) = fault_reactions(r.trace, r.fault_events, r.plant.events)
    assert f["reaction"] == "clutches_open" and f["as_expected"] and f["detected_after_s"] <= 0.04 + 1e-9
    kinds = [e.kind for e in r.plant.events]
    assert "tcm_commands_lost" in kinds and "tcm_commands_resumed" in kinds


# ---- what the rig expects and reports ----------------------------------------------------------------

@pytest.mark.parametrize("kind,message,params,cls", [
    ("drop", "ECM_EngineData", {}, "loss"), ("skip_counter", "ECM_EngineData", {}, "loss"),
    ("wrong_dlc", "ABS_VehicleData", {"dlc": 4}, "loss"), ("stuck_at", "ECM_EngineData", {}, "value"),
    ("unknown_id_flood", None, {"load_pct": 30}, "foreign"),
    ("jitter", "TCM_ClutchCmd", {"jitter_s": 0.015}, "timing"),      # held <= 20 ms: inside the 30 ms timeout
    ("jitter", "TCM_ClutchCmd", {"jitter_s": 0.035}, "loss"),
    ("delay", "ABS_VehicleData", {"delay_s": 0.02}, "timing"), ("delay", "ABS_VehicleData", {"delay_s": 0.025}, "loss"),
    ("burst_loss", "ECM_EngineData", {"burst_frames": 2, "period_s": 0.5}, "timing"),
    ("burst_loss", "ECM_EngineData", {"burst_frames": 3, "period_s": 0.5}, "loss"),       # a timeout per burst
    ("burst_loss", "ECM_EngineData", {"burst_frames": 1, "period_s": 0.04}, "loss"),      # 3 jumps in 10 frames
    ("burst_loss", "ECM_EngineData", {"burst_frames": 1, "period_s": 0.06}, "timing"),    # 2 in 10
])
def test_fault_class_from_kind_and_parameters(kind, message, params, cls):
    assert fault_class(kind, message, params) == cls


def test_value_and_timing_faults_expect_no_reaction_where_none_is_due(closed):
    """The metric used to expect limp-home for any fault on ECM_EngineData (a stuck pedal signal:
    no TCM can see it) and clutches_open for any fault on TCM_ClutchCmd (jitter within the timeout:
    nothing happens). The expectation now follows the kind, and the reaction is what was seen."""
    r = closed('[[faults]]\nmessage = "ECM_EngineData"\nkind = "stuck_at"\nsignal = "AccelPedalPosition"\n'
               'value = 80.0\nstart_s = 6.0\n'
               '[[faults]]\nmessage = "TCM_ClutchCmd"\nkind = "jitter"\njitter_s = 0.015\nstart_s = 3.0\n')
    jitter, pedal = fault_reactions(r.trace, r.fault_events, r.plant.events)       # in time order
    for f in (pedal, jitter):
        assert f["expected_reaction"] is None and f["reaction"] == "none" and f["as_expected"], f
        assert f["detected_after_s"] is None and f["flags"] == {}
    assert (pedal["fault_class"], jitter["fault_class"]) == ("value", "timing")
    assert not any(e.kind == "tcm_commands_lost" for e in r.plant.events)


def test_an_unexpected_reaction_is_reported_as_such(closed):
    """A jitter beyond the timeout loses TCM_ClutchCmd now and then: the rig expects clutches_open
    (the plant unpowers the actuators) and reports whether it happened."""
    r = closed('[[faults]]\nmessage = "TCM_ClutchCmd"\nkind = "jitter"\njitter_s = 0.05\nstart_s = 3.0\nend_s = 4.0\n')
    (f,) = fault_reactions(r.trace, r.fault_events, r.plant.events)
    assert f["fault_class"] == "loss" and f["expected_reaction"] == "clutches_open"
    assert f["as_expected"] == (f["reaction"] == "clutches_open")
    assert f["as_expected"] == any(e.kind == "tcm_commands_lost" and 3.0 <= e.t_s <= 4.5 for e in r.plant.events)


def test_summary_has_the_injector_summary_and_frame_errors_by_kind(closed, tmp_path, capsys):
    flood = closed('[[faults]]\nkind = "unknown_id_flood"\nload_pct = 30\nstart_s = 0.0\n')
    s = run_summary(flood, None)
    (inj,) = s["fault_injection"]["faults"]
    assert inj == flood.fault_events.summary()[0]
    assert inj["start_s"] == 0.0 and inj["first_affected_s"] == pytest.approx(0.01) and inj["frames_added"] > 19000
    assert s["fault_injection"]["events"] == [{"t_s": 0.0, "message": "0x7F0", "signal": None,
                                               "kind": "unknown_id_flood", "what": "begin"}]
    # the flood is foreign traffic, not frame errors of the contract
    assert flood.frame_errors == 0 and s["frames"]["errors"] == 0 and s["frames"]["errors_by_kind"] == {}
    assert s["frames"]["unknown_id"] == inj["frames_added"]
    assert format_frames_line(s["frames"]) == f"0 frame errors; {inj['frames_added']} frames with unknown ids (not errors of the contract)"
    skip = closed('[[faults]]\nmessage = "ECM_EngineData"\nkind = "skip_counter"\nstart_s = 6.0\nend_s = 7.0\n')
    k = run_summary(skip, None)["frames"]
    assert k["errors_by_kind"] == {"counter_jump": skip.frame_errors} and k["unknown_id"] == 0
    # the CLI writes it to summary.json and prints the line
    path = tmp_path / "s.toml"
    path.write_text('duration_s = 2.0\napp_pct = [[0.0, 0.0], [0.5, 30.0]]\nlever = [[0.0, "D"]]\n'
                    '[[faults]]\nmessage = "ABS_VehicleData"\nkind = "drop"\nstart_s = 1.0\nend_s = 1.5\n'
                    '[[faults]]\nkind = "unknown_id_flood"\nload_pct = 10\nstart_s = 0.5\n', encoding="utf-8")
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    import json
    doc = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))
    drop, fl = doc["fault_injection"]["faults"]
    assert (drop["kind"], drop["start_s"], drop["end_s"], drop["frames_dropped"]) == ("drop", 1.0, 1.5, 50)
    assert fl["frames_added"] == doc["frames"]["unknown_id"] > 0 and doc["frames"]["errors"] == 0
    assert [e["what"] for e in doc["fault_injection"]["events"]] == ["begin", "begin", "end"]
    out = capsys.readouterr().out
    assert f"0 frame errors; {fl['frames_added']} frames with unknown ids" in out
