"""The Ford CGEA 1.2 PT-CAN bus profile of the plant, checked with opendbc's own DBC through cantools.

The Ford DBC is not in this repository: it comes with the optional ``opendbc`` package (extra
``ford``); the tests that need it are skipped when it is not installed. Our TCM does not run in
the Ford profile (it reads our ECM/ABS frames), so the plant is driven directly: a fixed driver, a
scripted clutch command on our HIL frame TCM_ClutchCmd, and scripted Ford TCM frames.
"""
from __future__ import annotations

import math
import re
from importlib import resources
from pathlib import Path

import can
import cantools
import pytest

from dbc import Encoder, load_database
from dbc.enums import Lever
from plant.node import TX_MESSAGES, DriverInputs, PlantNode

ROOT = Path(__file__).resolve().parents[1]
TICK = 0.01


def _opendbc_file() -> Path:
    pytest.importorskip("opendbc", reason="the Ford profile needs the optional package opendbc (extra 'ford')")
    path = Path(str(resources.files("opendbc").joinpath("dbc", "ford_cgea1_2_ptcan_2011.dbc")))
    if not path.is_file():
        pytest.skip(f"the installed opendbc has no dbc/ford_cgea1_2_ptcan_2011.dbc ({path.parent})")
    return path


@pytest.fixture(scope="module")
def ford_db():
    """opendbc's DBC read by cantools here, independently of plant.ford."""
    return cantools.database.load_file(str(_opendbc_file()), strict=True)


def _driver(t: float) -> DriverInputs:
    return DriverInputs(app=min(0.4, 0.4 * t), brake=0.3 if t < 0.5 else 0.0, lever=Lever.D,
                        steering_rad=math.radians(10.0))


def _clutch_cmd(enc: Encoder, now: float, force_n: float) -> can.Message:
    return enc.encode("TCM_ClutchCmd", {"ClutchForceC1Setpoint": force_n, "ClutchForceC2Setpoint": 0.0,
                                        "SyncTargetP1": 1, "SyncTargetP2": 2}, now)


def _launch_force(now: float) -> float:
    return 0.0 if now < 0.5 else min(3500.0, 2500.0 * (now - 0.5))


# --------------------------------------------------------------------------
# the default profile is untouched
# --------------------------------------------------------------------------

def test_default_profile_is_byte_identical_and_unknown_profiles_refused():
    enc_a, enc_b = Encoder(), Encoder()
    a = PlantNode(driver=_driver)
    b = PlantNode(driver=_driver, profile="dct")
    assert a.ford is None and b.ford is None
    for k in range(150):
        now = k * TICK
        fa = a.step(now, [_clutch_cmd(enc_a, now, _launch_force(now))])
        fb = b.step(now, [_clutch_cmd(enc_b, now, _launch_force(now))])
        assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in fa] == \
               [(m.arbitration_id, bytes(m.data), m.timestamp) for m in fb]
    assert {m.arbitration_id for m in fa} <= {load_database().get_message_by_name(n).frame_id for n in TX_MESSAGES}
    with pytest.raises(ValueError, match="unknown bus profile"):
        PlantNode(profile="fordd")


def test_missing_opendbc_is_a_clear_error(monkeypatch):
    import plant.ford as ford

    real_files = ford.resources.files

    def no_opendbc(name):
        if name == "opendbc":
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real_files(name)

    monkeypatch.setattr(ford.resources, "files", no_opendbc)
    ford.load_ford_database.cache_clear()
    try:
        with pytest.raises(ford.FordDbcUnavailable, match=r"pip install 'dct-hil\[ford\]'"):
            PlantNode(profile="ford")
    finally:
        ford.load_ford_database.cache_clear()


# --------------------------------------------------------------------------
# a lockstep drive in the Ford profile, decoded with opendbc's DBC
# --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def drive(ford_db):
    """5 s: brake held, then pedal ramp to 40 % and a launch on C1 in 1st; every frame kept with the
    plant state at the instant it was sent."""
    plant = PlantNode(driver=_driver, profile="ford")
    enc = Encoder()
    ours = {m.frame_id: m for m in load_database().messages}
    rows = []
    for k in range(501):
        now = k * TICK
        frames = plant.step(now, [_clutch_cmd(enc, now, _launch_force(now))])
        pt = plant.powertrain
        state = {"rpm": pt.omega_engine_rad_s * 60 / (2 * math.pi), "kph": abs(pt.v_vehicle_m_s) * 3.6,
                 "pedal_pct": 100 * plant.driver_now.app, "brake": plant.driver_now.brake,
                 "wheel_rad_s": abs(pt.v_vehicle_m_s) / pt.params["vehicle.tyre_radius_m"],
                 "torque_nm": pt.engine_torque_net_nm, "demand_nm": pt.driver_demand_net_nm(),
                 "accel": plant._accel_m_s2, "coolant_c": pt.params["engine.coolant_temp_c"]}
        for f in frames:
            if f.arbitration_id in ours:
                rows.append((now, ours[f.arbitration_id].name, None, state, f))
            else:
                msg = ford_db.get_message_by_frame_id(f.arbitration_id)
                rows.append((now, msg.name, msg.decode(f.data, decode_choices=False), state, f))
    return plant, rows


def _ford(rows, name):
    out = [(t, d, s) for t, n, d, s, _ in rows if n == name]
    assert out, f"no {name} frame"
    return out


def test_ford_frames_match_the_plant_state_within_the_dbc_resolution(drive):
    _, rows = drive
    eps = 1e-6
    for t, d, s in _ford(rows, "EngVehicleSpThrottle_CG1"):
        assert abs(d["EngAout_N_Actl"] - s["rpm"]) <= 1.0 + eps, (t, d, s)          # 2 rpm/bit
        assert abs(d["Veh_V_ActlEng"] - s["kph"]) <= 0.005 + eps, (t, d, s)         # 0.01 kph/bit
        assert abs(d["ApedPos_Pc_ActlArb"] - s["pedal_pct"]) <= 0.05 + eps, (t, d, s)  # 0.1 %/bit
        assert d["VehVActlEng_D_Qf"] == 3 and d["ApedPosPcActl_D_Qf"] == 3
    for t, d, s in _ford(rows, "WheelSpeed_CG1"):
        for w in ("Fl", "Fr", "Rl", "Rr"):
            assert abs(d[f"Whl{w}_W_Meas"] - s["wheel_rad_s"]) <= 0.005 + eps, (t, d, s)
    for t, d, s in _ford(rows, "BrakeSysFeatures"):
        assert abs(d["Veh_V_ActlBrk"] - s["kph"]) <= 0.005 + eps
        assert d["VehVActlBrk_No_Cnt"] == 0 and d["VehVActlBrk_No_Cs"] == 0      # left at 0 (documented)
    for t, d, s in _ford(rows, "EngineData_4_CG1"):
        assert abs(d["TrnAin_Tq_Actl"] - s["torque_nm"]) <= 0.5 + eps, (t, d, s)    # 1 N m/bit
        assert abs(d["TrnAin_Tq_RqWoMdfy"] - s["demand_nm"]) <= 0.5 + eps, (t, d, s)
    for t, d, s in _ford(rows, "EngBrakeData"):
        assert d["BpedDrvAppl_D_Actl"] == (2 if s["brake"] > 0.02 else 1), (t, d, s)
    for t, d, s in _ford(rows, "BrakeSysFeatures_2"):
        assert abs(d["VehLongComp_A_Actl"] - s["accel"]) <= 0.0175 + eps, (t, d, s)
    for t, d, s in _ford(rows, "Engine_Data_6"):
        assert d["EngClnt_Te_Actl"] == pytest.approx(s["coolant_c"], abs=0.5)
    for t, d, s in _ford(rows, "EngineData_3_CG1"):
        assert d["AirAmb_Te_ActlFilt"] == pytest.approx(20.0, abs=0.125)
    for t, d, s in _ford(rows, "Steering_Wheel_Data_CG1"):
        assert d["SteWhlRelCalib_An_Sns"] == pytest.approx(10.0, abs=0.05)
    # unmapped signals carry physical 0, not their raw-0 extreme
    for t, d, s in _ford(rows, "TorqueDataEngFlags"):
        assert d["PrplWhlTot_Tq_LimMn"] == 0


def test_ford_frames_are_physically_sensible(drive):
    plant, rows = drive
    eng = _ford(rows, "EngVehicleSpThrottle_CG1")
    rpm = [d["EngAout_N_Actl"] for _, d, _ in eng]
    kph = [d["Veh_V_ActlEng"] for _, d, _ in eng]
    pedal = [d["ApedPos_Pc_ActlArb"] for _, d, _ in eng]
    # the scripted open-loop launch pulls the engine below idle but does not stall it; below the limiter
    assert 450 <= min(rpm) and max(rpm) <= 6500, (min(rpm), max(rpm))
    assert rpm[0] == 800 and not plant.powertrain.stalled
    assert kph[0] == 0.0 and kph[-1] > 10.0, kph[-1]                       # launched
    assert all(b >= a - 0.05 for a, b in zip(kph, kph[1:]))                 # no going backwards
    assert pedal[0] == 0.0 and pedal[-1] == 40.0
    rate = [d["ApedPos_PcRate_ActlArb"] for t, d, _ in eng if 0.05 < t < 0.95]
    assert all(r == pytest.approx(0.04, abs=0.04) for r in rate)          # 40 %/s = 0.04 %/ms, 0.04 per bit
    wtq = [d["PrplWhlTot_Tq_Actl"] for t, d, _ in _ford(rows, "TorqueDataEngFlags") if t > 2.0]
    assert all(100 < x < 3000 for x in wtq), wtq                            # driving torque at the wheels
    assert not plant.ford.encoder.saturations, plant.ford.encoder.saturations


def test_cycle_times_and_which_frames_are_sent(drive):
    from plant.ford import DCT_MESSAGES_KEPT, TX_MAP
    _, rows = drive
    times: dict[str, list[float]] = {}
    for t, name, _, _, _ in rows:
        times.setdefault(name, []).append(t)
    expected = {m.message: m.cycle_ms for m in TX_MAP}
    expected.update({n: 10 for n in DCT_MESSAGES_KEPT})
    assert set(times) == set(expected), set(times) ^ set(expected)        # no ECM/ABS frames of ours
    for name, cycle_ms in expected.items():
        gaps = {round(1000 * (b - a)) for a, b in zip(times[name], times[name][1:])}
        assert gaps == {cycle_ms}, (name, gaps)


def test_ford_tcm_torque_limit_and_status_are_read(ford_db):
    plant = PlantNode(driver=lambda t: DriverInputs(app=0.5, lever=Lever.D), profile="ford")
    enc = Encoder()
    lim = ford_db.get_message_by_name("TransData_1_CG1")
    gear = ford_db.get_message_by_name("TransGearData")
    torque = {}
    for k in range(401):
        now = k * TICK
        rx = [_clutch_cmd(enc, now, _launch_force(now))]
        if 2.0 <= now < 3.0 and k % 2 == 0:           # a Ford TCM's torque limit every 20 ms
            rx.append(can.Message(arbitration_id=lim.frame_id, is_extended_id=False, data=lim.encode(
                {"TrnAin_Tq_RqFstMx": 30, "TrnAin_Tq_RqSlwMxPrs": 200, "TrnAin_N_RqMxPrtct": 6500,
                 "TrnAinIdl_N_RqMn": 800})))
            rx.append(can.Message(arbitration_id=gear.frame_id, is_extended_id=False, data=gear.encode(
                {"GearPos_D_Trg": 2, "TrnShifActv_B_Actl": 1, "GearLvrPos_D_Actl": 3, "TrnGbox_Rt_Actl": 3.917,
                 "GboxOil_Te_Actl": 80, "TrnIpcDsplyRng_D_Actl": 0, "TrnShifMde_D_RqDrv": 0,
                 "TrnSrvcRqd_B_Rq": 0, "TrnCnvtClu_D_Actl": 0, "RtmTerrMdeChng_D_Rdy": 0,
                 "RtmTerrMde_D_Actl": 0, "GearRvrseActv_B_Actl": 0})))
        if k == 250:
            rx.append(can.Message(arbitration_id=lim.frame_id, is_extended_id=False, data=b"\x00\x01"))  # short
        for f in plant.step(now, rx):
            if f.arbitration_id == ford_db.get_message_by_name("EngineData_4_CG1").frame_id:
                torque[round(now, 2)] = ford_db.decode_message(f.arbitration_id, f.data)["TrnAin_Tq_Actl"]
    before = [v for t, v in torque.items() if 1.7 <= t < 2.0]
    limited = [v for t, v in torque.items() if 2.2 <= t < 3.0]
    after = [v for t, v in torque.items() if 3.3 <= t <= 4.0]
    assert min(before) > 60, before                       # half pedal, driving in 1st
    assert max(limited) <= 31, limited                    # min(fast 30, slow 200) N m
    assert min(after) > 60, after                         # the limit ends with the frames' timeout
    assert not plant.powertrain.stalled
    tcm = plant.ford.tcm
    assert tcm["TransGearData"]["GearPos_D_Trg"] == 2 and tcm["TransGearData"]["TrnShifActv_B_Actl"] == 1
    assert tcm["TransData_1_CG1"]["TrnAin_Tq_RqFstMx"] == 30
    assert plant.ford.rx_errors == 1                      # the short frame, counted, not raised
    assert plant.receiver.errors["unknown_id"] == 0      # Ford ids never reach our receiver


def test_no_id_collides_with_our_contract(ford_db):
    ours = {m.frame_id for m in load_database().messages}
    assert not ours & {m.frame_id for m in ford_db.messages}


def test_the_table_names_real_signals_and_the_docs_match_it(ford_db):
    from plant.ford import RX_MAP, TX_MAP
    doc = (ROOT / "docs" / "ford_profile.md").read_text(encoding="utf-8")
    assert all(m.cycle_time is None for m in ford_db.messages)      # why the cycle times are documented
    for m in TX_MAP:
        msg = ford_db.get_message_by_name(m.message)
        for s in m.signals:
            sig = msg.get_signal_by_name(s.signal)
            row = next((ln for ln in doc.splitlines() if f"`{m.message}.{s.signal}`" in ln), None)
            assert row is not None, f"{m.message}.{s.signal} missing from docs/ford_profile.md"
            cells = [c.strip() for c in row.strip("|").split("|")]
            assert cells[0] == s.quantity and cells[1] == s.si_unit, row
            assert cells[5] == (sig.unit or "-") and cells[6] == f"{sig.scale:g}, {sig.offset:g}, {sig.length}", row
            assert cells[7] == f"{m.cycle_ms} ms", row
        for k in m.constants:
            msg.get_signal_by_name(k)
            assert f"`{m.message}.{k}`" in doc
    for r in RX_MAP:
        msg = ford_db.get_message_by_name(r.message)
        for name in r.signals:
            msg.get_signal_by_name(name)
            assert re.search(rf"`{r.message}\.{name}` .*\| {r.cycle_ms} ms", doc), name


def test_doctests(ford_db):
    import doctest
    import plant.ford
    assert doctest.testmod(plant.ford).failed == 0
