"""The rig judges any TCM from the plant's truth (issue 27, section 3): shifts and launches found
from the plant alone, TCM_Status compared with them, and the TCM's faults reported with time and
cause. Stand-in TCMs are our TcmNode with one thing wrong, run in the in-process lockstep."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from dbc import crc8_sae_j1850, load_database
from hil.rig.runner import LockstepSession, run_lockstep
from hil.rig.scenario import load_scenario, parse_scenario
from hil.testing.summary import format_judgement, run_summary
from hil.testing.tcm_report import TIE_UP_TORQUE_NM
from hil.testing.truth import truth_events
from tcm.node import TcmNode

DRIVE = 'duration_s = {d}\napp_pct = [[0.0, 0.0], [0.5, 80.0]]\nlever = [[0.0, "D"]]\n'
DB = load_database()
TCM_IDS = {DB.get_message_by_name(m).frame_id for m in ("TCM_ClutchCmd", "TCM_TorqueRequest", "TCM_Status")}


class _Altering:
    """An encoder that lets ``alter(now_s, message, signals)`` change the signals first."""

    def __init__(self, inner, alter):
        self._inner, self._alter = inner, alter

    def encode(self, name, signals, now_s, *args, **kwargs):
        return self._inner.encode(name, self._alter(now_s, name, dict(signals)), now_s, *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._inner, name)


class StandIn(TcmNode):
    """Our TCM with ``alter`` between its controller and its encoder and ``mangle`` on its frames."""

    def __init__(self):
        super().__init__()
        self.encoder = _Altering(self.encoder, self.alter)

    def alter(self, now_s, name, signals):
        return signals

    def mangle(self, now_s, frames):
        return frames

    def step(self, now_s, frames=(), rx_times_s=None):
        return self.mangle(now_s, super().step(now_s, frames, rx_times_s))


class QuietStatus(StandIn):
    """Shifts as ours does, but TCM_Status keeps TargetGear = CurrentGear and never ShiftPhase 5."""

    def alter(self, now_s, name, signals):
        if name == "TCM_Status":
            signals.update(TargetGear=signals["CurrentGear"], ShiftPhase=0)
        return signals


class SwappedIdCrc(StandIn):
    """Its CRC covers the data id high byte first."""

    def mangle(self, now_s, frames):
        for f in frames:
            fid = f.arbitration_id
            f.data[0] = crc8_sae_j1850(bytes((fid >> 8, fid & 0xFF)) + bytes(f.data[1:8]))
        return frames


class DiesAt5s(StandIn):
    def mangle(self, now_s, frames):
        return [] if now_s >= 5.0 - 1e-9 else frames


class SyncTarget2(StandIn):
    """Asks for gear 2 on P1 (odd gears only) from 1 s."""

    def alter(self, now_s, name, signals):
        if name == "TCM_ClutchCmd" and now_s >= 1.0 - 1e-9:
            signals["SyncTargetP1"] = 2
        return signals


class Clamps(StandIn):
    """Clamps both clutches at 4000 N from ``at_s`` for 0.3 s."""

    at_s = 6.0

    def alter(self, now_s, name, signals):
        if name == "TCM_ClutchCmd" and self.at_s - 1e-9 <= now_s < self.at_s + 0.3 - 1e-9:
            signals.update(ClutchForceC1Setpoint=4000.0, ClutchForceC2Setpoint=4000.0)
        return signals


def drive(tcm_cls, duration_s, text=None):
    sc = parse_scenario("name = \"truth\"\n" + (text or DRIVE.format(d=duration_s)), "truth")
    session = LockstepSession(sc)
    if tcm_cls is not None:
        session.tcm = tcm_cls()
    try:
        while session.step():
            pass
    finally:
        session.close()
    r = session.result()
    return r, json.loads(json.dumps(run_summary(r, None)))


@pytest.fixture(scope="module")
def ours():
    return drive(None, 9.0)


@pytest.fixture(scope="module")
def quiet():
    return drive(QuietStatus, 9.0)


def _pairs(shifts):
    return [(s["from_gear"], s["to_gear"], round(s["t_start_s"] + s["duration_s"], 3)) for s in shifts]


def test_a_tcm_that_shows_no_shift_on_its_status_still_gets_its_shifts_and_launch(ours, quiet):
    _, s = quiet
    assert [(a, b) for a, b, _ in _pairs(s["shifts"])] == [(1, 2), (2, 3)], s["shifts"]
    assert all(x["found_by"] == "plant" for x in s["shifts"])
    assert s["launch"] is not None and s["launches"][0]["from_rest"] is True
    # the same plant, so the same shifts as ours: gears and locks equal, starts from the plant's
    # first evidence within 0.1 s of our TCM's decision on TCM_Status
    _, o = ours
    assert _pairs(s["shifts"]) == _pairs(o["shifts"])
    for a, b in zip(s["shifts"], o["shifts"]):
        assert 0.0 <= a["t_start_s"] - b["t_start_s"] <= 0.1, (a, b)
    assert s["shifts"] == o["truth"]["shifts"]          # found from the plant alone: identical
    kinds = [d["kind"] for d in s["truth"]["disagreements"]]
    assert kinds == ["launch_not_on_tcm_status", "shift_not_on_tcm_status", "shift_not_on_tcm_status"], kinds
    assert "1-2 shift the plant made" in format_judgement(s)


def test_our_tcm_is_judged_by_its_status_where_the_plant_agrees(ours):
    r, s = ours
    from hil.testing.metrics import summarize
    m = summarize(r.trace)
    assert s["shifts"] == m["shifts"] and s["launches"] == m["launches"]        # kept as they were
    assert s["truth"]["disagreements"] == []
    assert format_judgement(s) is None
    assert s["tcm_report"] == {"command_losses": [], "bad_crc": [], "tcm_heard": True, "silent_at_end": None,
                               "invalid_sync_targets": None, "clutch_tie_ups": []}


def test_a_claimed_gear_the_plant_is_not_in_is_a_disagreement(ours):
    r, _ = ours
    tr = {k: v.copy() for k, v in r.trace.items()}
    tr["gear"][(tr["t_s"] > 5.0) & (tr["t_s"] < 6.0)] = 4             # claims 4th, locked in 2nd
    from hil.testing.truth import judge
    d = judge(tr, [], [])["truth"]["disagreements"]
    claim = [x for x in d if x["kind"] == "claimed_gear_not_locked"]
    assert claim and claim[0]["claimed_gear"] == 4 and claim[0]["locked_gear"] == 2, d


def test_a_claimed_shift_without_torque_transfer_is_a_disagreement(ours):
    r, s = ours
    fake = dict(s["shifts"][0], t_start_s=8.0, from_gear=3, to_gear=4)     # the plant stays in 3rd
    from hil.testing.truth import judge
    j = judge(r.trace, s["shifts"] + [fake], s["launches"])
    assert [d["kind"] for d in j["truth"]["disagreements"]] == ["shift_claimed_not_in_plant"]
    assert fake not in j["shifts"]


def test_a_rolling_re_engagement_is_a_launch_not_from_rest():
    _, s = drive(None, 16.0, """duration_s = 16.0
app_pct = [[0.0, 0.0], [0.5, 40.0]]
lever = [[0.0, "D"]]
[[faults]]
message = "TCM_ClutchCmd"
kind = "drop"
start_s = 10.0
end_s = 12.0
""")
    found = s["truth"]["launches"]
    assert [x["from_rest"] for x in found] == [True, False], found
    assert found[1]["gear"] == s["launches"][1]["gear"] and found[1]["t_start_s"] >= 12.0
    (loss,) = s["tcm_report"]["command_losses"]
    assert loss["cause"] == "silence" and loss["t_s"] == 10.03 and loss["resumed_s"] == 12.01, loss
    f = s["faults"][0]
    assert f["detected_after_s"] == 0.03                       # the third missing frame


def test_a_tcm_whose_crc_covers_the_id_bytes_in_the_wrong_order_is_named():
    _, s = drive(SwappedIdCrc, 1.0)
    rep = s["tcm_report"]
    assert rep["tcm_heard"] is False
    by = {c["message"]: c for c in rep["bad_crc"]}
    assert set(by) == {"TCM_ClutchCmd", "TCM_TorqueRequest", "TCM_Status"}
    c = by["TCM_ClutchCmd"]
    assert c["id"] == "0x080" and c["first_t_s"] == 0.0 and c["frames"] == 101
    assert c["expected_crc"] != c["received_crc"] and "high byte first" in c["hint"]
    (never,) = rep["command_losses"]
    assert never["never_heard"] and never["cause"] == "crc" and never["rejected_frames"]["crc"] == 100   # the 1.00 s frame is not in yet
    text = format_judgement(s)
    assert "TCM never heard" in text and "TCM commands never received: crc (crc 100)" in text and "bad CRC: 101 frames of TCM_ClutchCmd (0x080)" in text


def test_a_tcm_killed_for_good_is_reported_silent_to_the_end():
    _, s = drive(DiesAt5s, 6.0)
    rep = s["tcm_report"]
    assert rep["silent_at_end"] == {"last_frame_s": 4.99, "silent_s": 1.01,
                                    "messages": ["TCM_ClutchCmd", "TCM_Status", "TCM_TorqueRequest"]}
    (loss,) = rep["command_losses"]
    assert loss["t_s"] == 5.03 and loss["resumed_s"] is None and loss["cause"] == "silence"
    assert "TCM silent from 4.99 s to the end" in format_judgement(s)


def test_invalid_synchronizer_targets_are_counted_with_the_first():
    _, s = drive(SyncTarget2, 2.0)
    v = s["tcm_report"]["invalid_sync_targets"]
    assert v == {"count": 100, "first_t_s": 1.01, "first_signal": "SyncTargetP1", "first_value": 2}, v


def test_both_clutches_clamped_outside_a_shift_is_a_tie_up(ours):
    """In 2nd with 3rd preselected, both clutches at 4000 N for 0.3 s: C1 drives through 3rd, C2
    drags back through 2nd, and the car, at 80 % pedal, is braked by the fight."""
    _, s = drive(Clamps, 7.0)
    (k,) = s["tcm_report"]["clutch_tie_ups"]
    assert k["in_shift"] is None and 6.0 <= k["t_s"] <= 6.2 and k["duration_s"] >= 0.2, k
    assert k["max_opposing_torque_nm"] > 5 * TIE_UP_TORQUE_NM and k["energy_j"] > 1000.0
    clean = ours[0].trace
    w = (clean["t_s"] >= k["t_s"]) & (clean["t_s"] < k["t_s"] + k["duration_s"])
    assert k["min_accel_m_s2"] < clean["accel_m_s2"][w].min() - 1.0, k
    assert "clutch tie-up at 6.1" in format_judgement(s) and "outside any shift" in format_judgement(s)


def test_a_tie_up_inside_a_shift_names_the_shift():
    class ClampsIn12(Clamps):
        at_s = 4.3
    _, s = drive(ClampsIn12, 5.5)
    ks = s["tcm_report"]["clutch_tie_ups"]
    assert ks and ks[0]["in_shift"] == "1-2", ks


def test_the_plant_finder_agrees_with_the_status_finder_on_a_bundled_drive():
    """Kickdown to 6th and back to 3rd: power-on and power-off, up and down, a skip downshift."""
    r = run_lockstep(load_scenario("kickdown_6th"))
    s = run_summary(r, None)
    found, launches = truth_events(r.trace)
    assert _pairs(found) == _pairs(s["shifts"])
    assert all(abs(a["t_start_s"] - b["t_start_s"]) <= 0.1 for a, b in zip(found, s["shifts"]))
    assert [x["gear"] for x in launches] == [x["gear"] for x in s["launches"]]
    assert s["truth"]["disagreements"] == [] and s["tcm_report"]["clutch_tie_ups"] == []


def test_a_claimed_shift_the_plant_made_as_a_re_engagement_is_kept_and_reported():
    """Our 1-2 with the commands lost 2 s just after it began: TCM_Status's 1-2 ends in the lock of
    2nd, which the plant reached by a rolling re-engagement (both clutches open 2 s)."""
    _, s = drive(None, 8.0, DRIVE.format(d=8.0) + '[[faults]]\nmessage = "TCM_ClutchCmd"\nkind = "drop"\n'
                 'start_s = 4.38\nend_s = 6.38\n')
    assert [(x["from_gear"], x["to_gear"]) for x in s["shifts"]] == [(1, 2)] and "found_by" not in s["shifts"][0]
    (d,) = [x for x in s["truth"]["disagreements"] if x["kind"] == "shift_claimed_plant_made_launch"]
    assert d["claimed"] == {"from_gear": 1, "to_gear": 2} and d["plant"] == {"gear": 2}, d
    assert len(s["launches"]) == 1                  # the re-engagement is not counted twice
    assert "ended in a lock the plant reached as a launch" in format_judgement(s)


BUNDLED = sorted(p.stem for p in (Path(__file__).parents[1] / "hil" / "scenarios").glob("*.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("name", BUNDLED)
def test_the_two_finders_agree_on_every_bundled_drive_of_ours(name):
    """Our TCM's drives: the plant's shifts are TCM_Status's (gears, locks; starts within 0.1 s),
    nothing disagrees but creep's creep to the lock (a launch from rest our TCM does not run as its
    launch phase), nothing in tcm_report but lost_tcm_commands' loss."""
    r = run_lockstep(load_scenario(name))
    s = run_summary(r, None)
    found, _ = truth_events(r.trace)
    done = [x for x in s["shifts"] if x["duration_s"] is not None]
    assert _pairs(found) == _pairs(done)
    assert all(abs(a["t_start_s"] - b["t_start_s"]) <= 0.1 for a, b in zip(found, done))
    kinds = [d["kind"] for d in s["truth"]["disagreements"]]
    assert kinds == (["launch_not_on_tcm_status"] if name == "creep" else []), s["truth"]["disagreements"]
    rep = s["tcm_report"]
    assert rep["clutch_tie_ups"] == [] and rep["bad_crc"] == [] and rep["silent_at_end"] is None
    assert rep["invalid_sync_targets"] is None and rep["tcm_heard"] is True
    assert len(rep["command_losses"]) == (1 if name == "lost_tcm_commands" else 0)
