"""Real-time runner: pacing and counters (unit), and closed loop in real time on the virtual bus
(one process) and on udp_multicast between processes (inside a private network namespace).

These tests assert behaviour (shift sequence, frames present, counters sane), never tight timing:
the machine is shared. Timing figures: bench/realtime.py.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hil.rig.buses import BusError, check_multicast_local, netns_argv, netns_available
from hil.cli import main
from hil.testing.summary import run_summary
from hil.logs.io import read_frames
from hil.rig.realtime import Ticker, TxLog, analyse_arrivals, error_stats, shift_agreement
from hil.rig.rt_clock import LEAD_S
from hil.rig.runner import run_lockstep
from hil.rig.scenario import parse_scenario
from plant.params import load_params

pytestmark = pytest.mark.realtime     # the wall clock: never beside another test under xdist

GROUP = "239.74.163.2"          # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4
PY = sys.executable

# the first 9 s of case 1: launch, 1-2 and 2-3 power-on upshifts
SHORT = textwrap.dedent("""
    name = "case1_9s"
    duration_s = 9.0
    app_pct = [[0.0, 0.0], [0.5, 80.0]]
    lever = [[0.0, "D"]]
""")


def _netns_reason() -> str | None:
    why = netns_available()
    if why:
        return f"udp_multicast tests run only in a private network namespace: {why}"
    try:
        import msgpack  # noqa: F401
    except ImportError:
        return 'udp_multicast needs msgpack: pip install "python-can[multicast]"'
    return None


NETNS_SKIP = _netns_reason()
needs_netns = pytest.mark.skipif(NETNS_SKIP is not None, reason=NETNS_SKIP or "")


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    d = tmp_path_factory.mktemp("scn")
    path = d / "case1_9s.toml"
    path.write_text(SHORT, encoding="utf-8")
    r = run_lockstep(parse_scenario(SHORT, str(path)))
    return path, run_summary(r, load_params())


ROOT = Path(__file__).resolve().parents[1]


def rt_env():
    """The environment of the real-time runs: SCHED_FIFO where permitted (the nodes fall back with a
    note where not). On this shared 2-core machine a SCHED_OTHER process was seen to wake up to
    150 ms late under load, which is a TCM timeout (30 ms), not a test of our code. Only the node
    processes get it, never pytest itself. DCT_HIL_TEST_RT_PRIORITY=0 turns it off."""
    env = dict(os.environ)
    env["DCT_HIL_RT_PRIORITY"] = env.get("DCT_HIL_TEST_RT_PRIORITY", "10")
    return env


def _run(argv, timeout, netns=False, **kw):
    argv = [str(a) for a in argv]
    if netns:           # a fresh network namespace (loopback only): udp_multicast cannot leave it
        argv = netns_argv(argv, **kw)
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=rt_env())


def _in_netns(argv, timeout):
    return _run(argv, timeout, netns=True)


# ---- pacing and statistics (no bus) ---------------------------------------------------------
class FakeClock:
    def __init__(self, overshoot):
        self.t = 100.0
        self.overshoot = overshoot

    def __call__(self):
        self.t += 1e-6              # every reading costs a microsecond (the spin terminates)
        return self.t

    def sleep(self, dt):
        self.t += dt + self.overshoot()


def test_ticker_keeps_absolute_deadlines_and_skips_without_burst():
    rng = np.random.default_rng(3)
    clk = FakeClock(lambda: float(rng.uniform(0, 2.5e-4)))     # sleep overshoot below the spin window
    t = Ticker(0.01, lead_s=0.001, spin_s=3e-4, clock=clk, sleep=clk.sleep)
    t.start(200.0)
    released = []
    for _ in range(500):
        k, skipped = t.wait_tick()
        assert skipped == 0
        assert clk.t >= t.release_time(k) - t.lead_s
        released.append(t.wait_until(t.release_time(k)))
    err = np.asarray(released) - (200.0 + 0.01 * np.arange(500))
    assert err.min() >= 0 and err.max() < 1e-5            # spun to the deadline: no drift at all
    clk.t += 0.047                                          # a 47 ms stall after tick 499's release
    k, skipped = t.wait_tick()
    assert (k, skipped) == (503, 3)                         # the missed cycles are not caught up in a burst
    assert clk.t > t.release_time(503)                      # tick 503 runs at once, late
    assert t.max_behind_s == pytest.approx(0.047 - 0.01, abs=1e-4)
    k2, skipped = t.wait_tick()
    assert (k2, skipped) == (504, 0)                        # and 504 is on its deadline again
    assert t.wait_until(t.release_time(504)) - t.release_time(504) < 1e-5
    # stopped inside its sleep (SIGSTOP, a stalled VM): the tick is judged when the sleep ends,
    # so it does not run with the time of a release 35 ms ago while newer frames wait on the bus
    clk.overshoot = lambda: 0.035
    k3, skipped = t.wait_tick()
    assert (k3, skipped) == (508, 3) and clk.t > t.release_time(508)


def test_analyse_arrivals_lost_frames_absence_and_jitter():
    rng = np.random.default_rng(1)
    t = np.arange(2000) * 0.01 + rng.exponential(1e-4, 2000)
    t[700] += 0.007                                         # very late, but still its own slot
    d = analyse_arrivals(t, 0.01)
    assert d["lost"] == 0 and d["absent"] == 0
    assert d["jitter_ms"]["max"] == pytest.approx(7.0, abs=0.5)
    assert d["jitter_ms"]["p50"] < 0.2
    gone = np.delete(t, [10, 11, 500])
    assert analyse_arrivals(gone, 0.01)["lost"] == 3
    restart = np.concatenate([t[:800], t[800:] + 2.0043])  # sender away 2 s, back with a new phase
    d = analyse_arrivals(restart, 0.01)
    assert d["lost"] == 0 and d["absent"] == 1 and d["absent_s"] == pytest.approx(2.014, abs=0.01)
    drift = np.arange(3000) * 0.01 * (1 + 80e-6)            # another crystal: 80 ppm
    assert analyse_arrivals(drift, 0.01)["jitter_ms"]["max"] < 1e-6


def test_tcm_silences_merge_its_messages_and_name_a_cause():
    """The TCM's frames stopping for more than 2.5 cycles is an episode; its three messages going
    quiet together are one; the cause is an injected fault, a node the machine held off the CPU,
    or else the TCM itself. One slot missed (a late or lost frame) is no silence."""
    from hil.rig.faults import Fault
    from hil.rig.rt_tcm import tcm_silences
    from hil.rig.rt_stats import merge_silences, silences
    t = np.arange(600) * 0.01
    one_lost = np.delete(t, [50])
    assert silences(one_lost, 0.01) == []                   # a gap of 2 cycles
    stall = t[(t < 2.005) | (t > 2.125)]                    # quiet from 2.00 to 2.13
    (ep,) = silences(stall, 0.01)
    assert ep[0] == pytest.approx(2.0) and ep[1] == pytest.approx(0.13)
    status = np.arange(120) * 0.05                          # a 50 ms message over the same stall
    status = status[(status < 2.005) | (status > 2.125)]
    merged = merge_silences({"TCM_ClutchCmd": silences(stall, 0.01), "TCM_Status": silences(status, 0.05),
                             "TCM_TorqueRequest": []})
    assert merged == [{"t_s": 2.0, "gap_ms": 150.0, "messages": ["TCM_ClutchCmd", "TCM_Status"]}]
    cyc = {0x100: (0.01, "TCM_ClutchCmd", "TCM"), 0x101: (0.01, "ECM_EngineData", "ECM")}
    arrivals = {0x100: list(stall), 0x101: list(stall)}     # the ECM's gap is the plant's, not counted
    (own,) = tcm_silences(arrivals, cyc, [])
    assert own["cause"] == "tcm" and own["messages"] == ["TCM_ClutchCmd"]
    held = [{"node": "plant", "t_s": 2.05, "desched_ms": 90.0, "late_ms": 95.0}]
    assert tcm_silences(arrivals, cyc, held)[0]["cause"] == "rig descheduled"
    assert tcm_silences(arrivals, cyc, [{**held[0], "node": "tcm"}])[0]["cause"] == "tcm descheduled"
    short = [{**held[0], "desched_ms": 25.0}]               # off the CPU for a sixth of it: no cause
    assert tcm_silences(arrivals, cyc, short)[0]["cause"] == "tcm"
    drop = [Fault(message="TCM_ClutchCmd", kind="drop", start_s=1.9, end_s=2.1)]
    assert tcm_silences(arrivals, cyc, held, drop)[0]["cause"] == "injected fault"
    other = [Fault(message="TCM_Status", kind="drop", start_s=1.9, end_s=2.1)]
    assert tcm_silences(arrivals, cyc, [], other)[0]["cause"] == "tcm"


def test_txlog_counts_late_frames_and_skipped_slots():
    tx = TxLog()
    ecm = 0x100
    for k in range(100):
        if k in (40, 41):
            continue                                        # two skipped slots
        late = 0.002 if k == 60 else 5e-5
        tx.add(ecm, k * 0.01, k * 0.01 + late)
    d = tx.per_message()["ECM_EngineData"]
    assert d["n"] == 98 and d["skipped_slots"] == 2 and d["late"] == 1
    assert d["max"] == pytest.approx(2.0) and d["p50"] == pytest.approx(0.05)
    assert error_stats([])["p99"] is None
    w = tx.window(0.2, 0.5)
    assert len(w.err["ECM_EngineData"]) == 31 - 2          # slots 20..50, less the two skipped


def test_udp_multicast_refused_unless_routed_via_loopback(monkeypatch):
    import hil.rig.buses as buses
    monkeypatch.setattr(buses, "route_to", lambda g: f"multicast {g} dev eth0 src 192.0.2.2\n")
    with pytest.raises(BusError, match="refusing group"):
        check_multicast_local(GROUP)
    check_multicast_local(GROUP, allow_network=True)
    monkeypatch.setattr(buses, "route_to", lambda g: f"multicast {g} dev lo \n")
    check_multicast_local(GROUP)
    monkeypatch.setattr(buses, "route_to", lambda g: "")
    with pytest.raises(BusError, match="no route"):
        check_multicast_local(GROUP)


def test_the_virtual_bus_has_a_channel_of_its_own_when_none_is_named(monkeypatch):
    """`dct-hil run case1 --realtime` (the README's line) with no channel given or configured:
    the in-process bus gets DEFAULT_VIRTUAL_CHANNEL; a socketcan bus without one is still refused."""
    import hil.rig.buses as buses
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(buses.can.util, "load_config", lambda config: dict(config))   # no ~/.canrc either
    assert buses.bus_settings("virtual")["channel"] == buses.DEFAULT_VIRTUAL_CHANNEL
    assert buses.bus_settings("virtual", "rt-test")["channel"] == "rt-test"
    with pytest.raises(BusError, match="no --channel given for interface 'socketcan'"):
        buses.bus_settings("socketcan")


def test_run_options_need_realtime(short, tmp_path, capsys):
    path, _ = short
    assert main(["run", str(path), "--interface", "socketcan", "--out", str(tmp_path)]) == 2
    assert "need --realtime" in capsys.readouterr().err
    assert main(["run", str(path), "--realtime", "-i", "virtual", "-c", "x", "--tcm-command", "true",
                 "--out", str(tmp_path)]) == 2
    assert main(["run", str(path), "--lead-ms", "2", "--out", str(tmp_path)]) == 2
    assert "need --realtime" in capsys.readouterr().err
    assert main(["run", str(path), "--realtime", "-i", "virtual", "-c", "x", "--lead-ms", "10",
                 "--out", str(tmp_path)]) == 2
    assert "--lead-ms 10.0: must be in [0, 10)" in capsys.readouterr().err


# ---- closed loop in real time -------------------------------------------------------------------
def _shift_outline(shifts):
    keys = ("from_gear", "to_gear", "kind", "t_start_s", "duration_s", "max_abs_jerk_m_s3")
    return [{k: x.get(k) for k in keys} for x in shifts]


def _check_realtime_summary(s, reference, processes):
    # on a failure, the shifts' kinds and starts: a 1-2 once came out 90 ms short here (not
    # reproduced), and the durations alone could not say whether it had become another kind of shift
    assert shift_agreement(s["shifts"], reference["shifts"]) == [], \
        {"real time": _shift_outline(s["shifts"]), "lockstep": _shift_outline(reference["shifts"]),
         "overruns": s["realtime"].get("overruns")}
    assert s["frames"]["errors"] == 0
    assert not s["stalled"]
    rt = s["realtime"]
    assert rt["processes"] == processes
    for key in ("p50", "p99", "p999", "max"):
        assert rt["period_error_ms"][key] is not None and rt["period_error_ms"][key] >= 0
    assert set(rt["per_message"]) == {"ECM_EngineData", "ECM_EngineTemp", "ABS_VehicleData", "GSM_Lever",
                                      "HIL_ShaftSpeeds", "HIL_ActuatorFeedback", "TCM_ClutchCmd",
                                      "TCM_TorqueRequest", "TCM_Status"}
    ecm = rt["per_message"]["ECM_EngineData"]
    assert 850 <= ecm["n"] <= 905                                    # 9 s of a 10 ms message
    assert rt["per_message"]["ECM_EngineTemp"]["n"] in range(85, 92)
    for node, t in rt["ticks"].items():            # every tick of the 9 s either ran or was counted as skipped
        assert 898 <= t["ticks"] + t["skipped_ticks"] <= 903, (node, t)
    # sane counters, not timing: frames may be late on a loaded machine, and a tick more than a
    # period late is skipped (its frames' slots stay empty), but no frame is lost otherwise: at
    # most one slot per message a node sends (plant 6, TCM 3) per tick it skipped (and per tick
    # whose frames went out more than 0.9 cycle late, which the bus monitor counts in the next
    # slot: two such ticks allowed)
    # overruns: a count over every node's ticks (ready after the release; on a loaded VM most of a
    # second process's ticks can be), so no more than all of them
    assert 0 <= rt["overruns"] <= sum(t["ticks"] for t in rt["ticks"].values())
    assert rt["overruns"] == sum(t["overruns"] for t in rt["ticks"].values())
    skipped = sum(t["skipped_ticks"] for t in rt["ticks"].values())
    assert skipped <= 0.03 * 900, rt["ticks"]
    assert rt["lost_frames"] <= 9 * (skipped + 2) and rt["send_errors"] == 0, (
        rt["lost_frames"], {name: d["lost"] for name, d in rt["bus"].items()}, rt["ticks"])
    for name, d in rt["bus"].items():
        assert d["absent"] == 0, (name, d)
    assert 0 < rt["cpu_pct"]["plant"] < 100
    assert s["duration_s"] == pytest.approx(9.0)
    assert s["realtime_factor"] == pytest.approx(1.0, abs=0.1)


def _check_outputs(out: Path, lockstep_rows: int):
    trace = out / "trace.csv"
    # one row per scenario tick the plant ran: a tick it skipped (a stalled VM: counted in the
    # summary, tolerated by _check_realtime_summary) has no row
    skipped = json.loads((out / "summary.json").read_text())["realtime"]["ticks"]["plant"]["skipped_ticks"]
    assert len(trace.read_text().splitlines()) == lockstep_rows - skipped + 1
    frames = read_frames(out / "can.log")
    ids = set(np.unique(frames.can_id).tolist())
    assert {0x080, 0x090, 0x0A0, 0x0B0, 0x100, 0x120, 0x140, 0x1A0, 0x300} <= ids
    t = frames.t
    assert t.min() > -0.05 and t.max() < 9.1 and len(t) > 7000


#: real-time runs of a test when the machine disturbs them (see _undisturbed_run)
RT_ATTEMPTS = 3


def _undisturbed_run(argv, out: Path, netns=False):
    """A real-time run the machine did not disturb: (completed process, summary).

    A run whose summary reports ``realtime.descheduled`` episodes (a node held off the CPU past
    the receivers' timeout: a stalled VM) is not comparable with lockstep, so it is run again, up
    to RT_ATTEMPTS times; then the test skips, saying so. A regression that holds the loop off
    the CPU at every tick (blocking I/O in it) is no machine stall: more than a few per cent of
    the ticks fails."""
    d = None
    for _ in range(RT_ATTEMPTS):
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        r = _run([*argv, "--out", out], timeout=120, netns=netns)
        assert r.returncode == 0, r.stdout + r.stderr
        s = json.loads((out / "summary.json").read_text())
        rt = s["realtime"]
        d = rt["descheduled"]
        assert len(d["episodes"]) <= 0.03 * rt["ticks"]["plant"]["ticks"], d
        if not d["episodes"]:
            return r, s
        assert "the machine held a node off the CPU" in r.stdout          # and the user was told
    pytest.skip(f"the machine held the rig off the CPU past the receive timeouts in {RT_ATTEMPTS} runs "
                f"(last: {len(d['episodes'])} time(s), worst {d['max_ms']} ms): not comparable with lockstep here")


def test_realtime_virtual_one_process_matches_lockstep(short, tmp_path):
    path, ref = short
    out = tmp_path / "out"
    r, s = _undisturbed_run([PY, "-m", "hil", "run", path, "--realtime", "--interface", "virtual",
                             "--channel", "rt-test", "--lead-ms", "2.5"], out)
    assert "real time on virtual rt-test (1 process" in r.stdout
    assert s["realtime"]["lead_ms"] == 2.5
    _check_realtime_summary(s, ref, processes=1)
    assert s["realtime"]["tcm"] == "ours (in-process)"
    assert s["realtime"]["per_message"]["TCM_ClutchCmd"]["measured_by"] == "sender (tcm)"
    _check_outputs(out, 901)


@needs_netns
def test_udp_multicast_refused_in_namespace_without_multicast_route(short, tmp_path):
    path, _ = short
    r = _run([PY, "-m", "hil", "run", path, "--realtime", "-i", "udp_multicast", "-c", GROUP, "--out", tmp_path],
             timeout=60, netns=True, multicast_route=False)
    assert r.returncode == 2, r.stderr
    assert "refusing group 239.74.163.2" in r.stderr


@needs_netns
def test_realtime_two_processes_on_udp_multicast_match_lockstep(short, tmp_path):
    path, ref = short
    out = tmp_path / "out"
    r, s = _undisturbed_run([PY, "-m", "hil", "run", path, "--realtime", "--interface", "udp_multicast",
                             "--channel", GROUP], out, netns=True)
    _check_realtime_summary(s, ref, processes=2)
    rt = s["realtime"]
    assert rt["lead_ms"] == LEAD_S * 1e3                    # the default
    assert rt["tcm"] == "ours (process)" and rt["tcm_exit_code"] == 0
    # what the TCM process learned comes back in its stats: the lockstep drive's, within the
    # real-time drive's own differences
    for c in ("c1", "c2"):
        assert s["tcm_adaptation"][c]["ratio"] == pytest.approx(ref["tcm_adaptation"][c]["ratio"], abs=0.02), \
            (s["tcm_adaptation"], ref["tcm_adaptation"])
    assert s["tcm_adaptation"]["c1"]["learned_s"] > 1.0
    assert rt["per_message"]["TCM_Status"]["measured_by"] == "sender (tcm)"
    assert rt["cpu_pct"]["tcm"] > 0
    assert rt["bus_io"]["plant"]["own_dropped"] > 0          # its own datagrams came back and were dropped
    assert rt["receiver_errors"]["tcm"]["counter_jump"] == 0
    kinds = [e["kind"] for e in rt["events"]]
    assert "tcm_heard" in kinds and "scenario_start" in kinds
    _check_outputs(out, 901)


@needs_netns
def test_tcm_stops_and_restarts_mid_drive(tmp_path):
    """The TCM process dies during the drive and a new one starts 2 s later: the plant opens the
    clutches and reports it, the new TCM starts in neutral, picks the gear for the speed and
    drives on; nobody is reset by hand."""
    scn = tmp_path / "drive.toml"
    scn.write_text('name = "drive"\nduration_s = 13.0\napp_pct = [[0.0, 0.0], [0.5, 60.0]]\nlever = [[0.0, "D"]]\n')
    tcm = f"{PY} -m hil tcm --status-interval 0"
    cmd = f"sh -c 'timeout -s TERM 5 {tcm}; sleep 2; exec {tcm}'"
    r = _in_netns([PY, "-m", "hil", "run", scn, "--realtime", "-i", "udp_multicast", "-c", GROUP,
                   "--tcm-command", cmd, "--out", tmp_path], timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    ev = [(e["kind"], e["t_s"]) for e in s["plant_events"]]
    # outages: each tcm_commands_lost to the next tcm_commands_resumed (a loaded machine may add
    # blips of a tick or two; the TCM's death is the one that lasts)
    outages = [(t, next((t2 for k2, t2 in ev if k2 == "tcm_commands_resumed" and t2 > t), None))
               for k, t in ev if k == "tcm_commands_lost"]
    long = [(a, b) for a, b in outages if b is None or b - a > 1.0]
    assert len(long) == 1 and long[0][1] is not None, ev
    lost, back = long[0]
    # the outage: the 2 s sleep plus the new process's start to its first frame (imports of
    # python-can, numba, the TCM: 1.4 s on an idle machine, 4.2 s measured in a clean-clone CI
    # with the plant's real-time loop on the other core)
    assert 1.5 < back - lost < 8.0, ev
    tr = np.genfromtxt(tmp_path / "trace.csv", delimiter=",", names=True)
    t, v = tr["t_s"], tr["v_kmh"]
    i_lost, i_back = np.searchsorted(t, lost), np.searchsorted(t, back)
    # detection (<= 3 cycles) plus the actuators' fall from the clamp force at their rate
    # (5500 N at 30000 N/s: 0.18 s) before both clutches are open
    away = slice(i_lost + 25, i_back)
    assert np.all(tr["force_c1_n"][away] < 50) and np.all(tr["force_c2_n"][away] < 50)   # both clutches open
    assert np.all(tr["commands_lost"][away] == 1)
    assert v[-1] > v[i_back] + 10, (v[i_back], v[-1])      # the new TCM drives on
    assert tr["gear"][-1] >= 2 and not s["stalled"]
    assert "tcm_commands_lost" in r.stderr and "tcm_commands_resumed" in r.stderr   # reported live
    # the bus monitor saw the TCM go quiet, with no other cause: the TCM's own silence
    quiet = [e for e in s["realtime"]["tcm_silences"]["episodes"] if e["gap_ms"] > 1000.0]
    assert len(quiet) == 1 and quiet[0]["cause"] == "tcm" and "TCM_ClutchCmd" in quiet[0]["messages"], quiet
    assert lost - 0.1 < quiet[0]["t_s"] < lost and quiet[0]["gap_ms"] > (back - lost) * 1e3 - 100.0, (quiet, ev)


@needs_netns
def test_a_stalling_external_tcm_is_reported_as_its_own_silence(tmp_path):
    """An external TCM held still for 150 ms every 3 s (SIGSTOP, as a firmware that misses its
    cycle would be): the rig's bus monitor reports the silences with the cause "tcm" (the rig ran
    on time), prints a warning, and the plant opened the clutches meanwhile."""
    scn = tmp_path / "drive.toml"
    scn.write_text('name = "drive"\nduration_s = 10.0\napp_pct = [[0.0, 0.0], [0.5, 40.0]]\nlever = [[0.0, "D"]]\n')
    tcm = f"{PY} -m hil tcm --status-interval 0"
    cmd = (f"sh -c '{tcm} & p=$!; while kill -0 $p 2>/dev/null; do sleep 3; kill -STOP $p; sleep 0.15; "
           f"kill -CONT $p; done'")
    r = _in_netns([PY, "-m", "hil", "run", scn, "--realtime", "-i", "udp_multicast", "-c", GROUP,
                   "--tcm-command", cmd, "--out", tmp_path], timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    eps = s["realtime"]["tcm_silences"]["episodes"]
    stalls = [e for e in eps if e["cause"] == "tcm" and e["gap_ms"] >= 140.0]
    assert stalls, eps
    assert all({"TCM_ClutchCmd", "TCM_Status"} <= set(e["messages"]) for e in stalls), stalls
    assert all(e["gap_ms"] < 1000.0 for e in stalls), stalls
    assert "the TCM went quiet on the bus" in r.stdout, r.stdout[-2000:]
    kinds = [e["kind"] for e in s["plant_events"]]
    assert "tcm_commands_lost" in kinds and "tcm_commands_resumed" in kinds, kinds


@needs_netns
def test_plant_restarts_under_a_running_tcm(tmp_path):
    """`dct-hil tcm` runs on; a plant drives a scenario, stops, and a new plant drives it again:
    the TCM reports the plant lost and back, leaves limp-home by itself, and the second drive
    shifts like the first."""
    scn = tmp_path / "launch.toml"
    # 7 s: the 1-2 (decided near 4 s) has time to finish even when a tick or two is late
    scn.write_text('name = "launch"\nduration_s = 7.0\napp_pct = [[0.0, 0.0], [0.5, 80.0]]\nlever = [[0.0, "D"]]\n')
    bus = f"-i udp_multicast -c {GROUP} --status-interval 0"
    script = (f"{PY} -m hil tcm {bus} --stats-out {tmp_path}/tcm.json --duration 60 & T=$!; "
              f"{PY} -m hil plant {bus} --scenario {scn} --out {tmp_path}/a --wait-timeout 30 || exit 1; "
              f"sleep 0.5; "
              f"{PY} -m hil plant {bus} --scenario {scn} --out {tmp_path}/b --wait-timeout 30 || exit 1; "
              f"kill -TERM $T; wait $T")
    r = _in_netns(["sh", "-c", script], timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    tcm = json.loads((tmp_path / "tcm.json").read_text())
    kinds = [e["kind"] for e in tcm["events"]]
    assert kinds.count("plant_lost") >= 1 and "plant_back" in kinds, kinds
    assert kinds[kinds.index("plant_lost"):].count("limp_home_off") >= 1, kinds
    a = json.loads((tmp_path / "a" / "summary.json").read_text())
    b = json.loads((tmp_path / "b" / "summary.json").read_text())
    same = [x["to_gear"] for x in a["shifts"]] == [2] and shift_agreement(b["shifts"], a["shifts"]) == []
    stalls = a["realtime"]["descheduled"]["episodes"] + b["realtime"]["descheduled"]["episodes"]
    if not same and (stalls or tcm["ticks"]["descheduled_over_timeout"]):
        pytest.skip(f"the drives were not compared: the machine held the rig off the CPU ({stalls[:3]}, "
                    f"TCM {tcm['ticks']['descheduled_max_ms']} ms); shifts {a['shifts']} / {b['shifts']}")
    def brief(run):     # what a failure needs to tell a timing flake from a control change
        return ([{k: s.get(k) for k in ("from_gear", "to_gear", "t_start_s", "duration_s", "jerk_m_s3")}
                 for s in run["shifts"]], {k: run["realtime"].get(k) for k in ("overruns", "late_frames")})
    assert same, (shift_agreement(b["shifts"], a["shifts"]), "first:", brief(a), "second:", brief(b))
    assert b["realtime"]["startup_s"] >= 0.9        # waited for the TCM to leave limp-home (1 s of data)
    assert tcm["errors_total"] < 20                 # a new plant's counters restart: a jump per message at most
    assert math.isfinite(tcm["cpu_pct"])


def test_realtime_flood_is_no_frame_error():
    """As in lockstep: an unknown-id flood is counted by kind, not as errors of the contract."""
    from hil.rig.realtime import run_realtime
    sc = parse_scenario(textwrap.dedent("""
        name = "rt_flood"
        duration_s = 2.0
        app_pct = [[0.0, 0.0], [0.3, 30.0]]
        [[faults]]
        kind = "unknown_id_flood"
        start_s = 0.5
        end_s = 1.5
        load_pct = 20.0
    """))
    r = run_realtime(sc)
    assert r.frame_errors_by_kind["unknown_id"] > 400          # ~800 frames at 20 % for 1 s
    assert r.frame_errors == sum(n for k, n in r.frame_errors_by_kind.items() if k != "unknown_id")


def _stalled_run(monkeypatch, stall):
    """A 2 s real-time run whose plant step stalls once, 80 ms, the way ``stall`` does it."""
    from hil.rig.realtime import run_realtime
    from plant.node import PlantNode
    orig = PlantNode.step
    stalled = []

    def step(self, now_s, frames, rx_times_s=None):
        if not stalled and now_s >= 1.0:          # plant time (the scenario starts a little later)
            stalled.append(now_s)
            stall(0.08)
        return orig(self, now_s, frames, rx_times_s)

    monkeypatch.setattr(PlantNode, "step", step)
    sc = parse_scenario('name = "rt_stall"\nduration_s = 2.0\napp_pct = [[0.0, 0.0], [0.3, 30.0]]\n')
    r = run_realtime(sc)
    assert stalled
    return sc, r


def test_skipped_ticks_are_counted_to_the_end_of_the_scenario(monkeypatch):
    """A stall makes the plant skip ticks; the summary's window is the scenario's whole span
    (to the last row's time, not rows x period), so every tick either ran or counts as skipped.
    The stall is made here (the plant sleeps 80 ms once): a real one, not a number put in. Off the
    CPU, so it is reported as descheduled: the machine's, not the step's."""
    import time as _time

    from hil.rig.realtime import TICK_S
    sc, r = _stalled_run(monkeypatch, _time.sleep)
    t = r.realtime["ticks"]["plant"]
    rows = len(r.trace["t_s"])
    assert t["skipped_ticks"] >= 6, t
    assert t["ticks"] == rows, (rows, t)           # the window holds every tick that ran
    assert t["ticks"] + t["skipped_ticks"] == round(sc.duration_s / TICK_S) + 1, t
    d = r.realtime["descheduled"]
    # the stall, once (not again in the ticks it made the plant skip); the machine may add its own
    ours = [e for e in d["episodes"] if e["late_ms"] >= 70.0]
    assert len(ours) == 1 and 70.0 <= ours[0]["desched_ms"] <= ours[0]["late_ms"], d
    assert {e["node"] for e in d["episodes"]} == {"plant"} and t["descheduled_over_timeout"] == len(d["episodes"])


def test_a_step_slow_on_the_cpu_is_not_called_descheduled(monkeypatch):
    """The same 80 ms stall, but spent computing (a slow step is our code's doing): the ticks are
    skipped just the same, and nothing is blamed on the machine -- unless the machine did stall
    it too, which shows as the thread having had less than the wall time on the CPU."""
    import time as _time

    def spin(dt):
        c0, t0 = _time.thread_time(), _time.perf_counter()
        while _time.perf_counter() - t0 < dt:
            pass
        spin.cpu_share = (_time.thread_time() - c0) / (_time.perf_counter() - t0)

    _, r = _stalled_run(monkeypatch, spin)
    t = r.realtime["ticks"]["plant"]
    assert t["skipped_ticks"] >= 6, t
    if spin.cpu_share < 0.75:
        pytest.skip(f"the machine took the CPU during the spin ({spin.cpu_share:.0%} of it ours)")
    d = r.realtime["descheduled"]
    assert not [e for e in d["episodes"] if e["late_ms"] >= 70.0], d      # the spin's tick is not blamed


def _engine_frames(t_bus_s, real0):
    """ECM_EngineData frames stamped as a bus stamps them: realtime of arrival (real0 + t)."""
    from dbc import Encoder, load_database
    enc = Encoder(load_database())
    sig = {"EngineRunning": 1, "IdleActive": 0, "TorqueInterventionActive": 0, "EngineSpeed": 2000.0,
           "EngineTorqueActual": 50.0, "EngineTorqueDriverDemand": 50.0, "AccelPedalPosition": 20.0}
    out = []
    for t in t_bus_s:
        m = enc.encode("ECM_EngineData", sig, 0.0)
        m.timestamp = real0 + t
        out.append(m)
    return out


def test_a_receiver_that_was_late_times_nothing_out_a_silent_sender_still_does():
    """Fed with the frames' arrival times (hil.rig.realtime.arrival_times), a TCM that drains 100 ms
    late (descheduled) finds the ten frames that arrived meanwhile: no timeout. Fed at its own
    tick time, the same frames would show a 100 ms gap, a timeout. A sender that really was
    silent for 100 ms times out either way."""
    from hil.rig.realtime import arrival_times
    from tcm.node import TcmNode
    real0 = 1.7e9

    def run(bus_times, with_arrival):
        node = TcmNode()
        frames = _engine_frames(bus_times, real0)            # one sender: its counter runs on
        first, rest = frames[:1], frames[1:]
        node.step(0.0, first, arrival_times(first, real0, 0.0, 0.0) if with_arrival else None)
        now = 0.11                                            # the node's next tick: 100 ms late
        node.step(now, rest, arrival_times(rest, real0, 0.0, now) if with_arrival else None)
        return node.receiver.status("ECM_EngineData", now)

    steady = [0.01 * i for i in range(11)]                     # a frame every 10 ms, 0 .. 0.10 s
    late = run(steady, with_arrival=True)
    assert late.timeouts == 0 and not late.timed_out and late.accepted == 11
    assert run(steady, with_arrival=False).timeouts == 1           # what a drain-time stamp would say
    silent = [0.0, 0.10]                                        # the sender stopped for 100 ms
    assert run(silent, with_arrival=True).timeouts == 1


def test_arrival_times_clamp_to_the_tick_and_ignore_foreign_stamps():
    from hil.rig.realtime import ARRIVAL_SANE_S, arrival_times
    real0 = 1.7e9
    fr = _engine_frames([0.995, 1.004, 1.02, 0.5, 5.0], real0)
    fr.append(_engine_frames([0.0], 0.0)[0])                   # a stamp on another clock (scenario time)
    fr[-1].timestamp = float("nan")
    got = arrival_times(fr, real0, prev_s=1.0, now_s=1.01, drained_s=1.012)
    # before the previous tick -> the previous tick; after the drain -> the drain; off by more than
    # ARRIVAL_SANE_S (or not a number) -> the tick's own time
    assert got[:3] == [1.0, pytest.approx(1.004), pytest.approx(1.012)]
    assert got[3] == 1.0 and ARRIVAL_SANE_S < 4.0 and got[4] == 1.01 and got[5] == 1.01


def test_stopping_a_tcm_leaves_nothing_of_its_process_group_even_a_stopped_member(tmp_path):
    """An external TCM run under a wrapper shell, its real process held by SIGSTOP when the rig
    stops it (a firmware stalled on purpose, as test_an_external_tcm_held_still_is_reported_quiet
    does every 4 s): SIGTERM ends the shell, but a stopped process acts on no signal but SIGKILL
    and SIGCONT, so the TCM used to stay, stopped for ever, holding the rig's stdout open: the
    replay had printed PASS and its caller waited for EOF until its timeout. Now the whole group
    is gone when stop() returns, and the pipe it held is closed."""
    import os
    import time as tm

    from hil.rig.rt_tcm import _TcmChild
    ready = tmp_path / "ready"
    inner = f"{sys.executable} -c 'import time; time.sleep(120)'"
    script = f"{inner} & p=$!; kill -STOP $p; touch {ready}; wait $p"
    r, w = os.pipe()
    real_stdout = os.dup(1)
    os.dup2(w, 1)                      # the child inherits the write end as its stdout, as a rig's does
    try:
        child = _TcmChild(["sh", "-c", script], {"interface": "virtual", "channel": "x"}, None, None, "test")
    finally:
        os.dup2(real_stdout, 1)
        os.close(real_stdout)
        os.close(w)
    pgid = child.proc.pid
    t_end = tm.monotonic() + 10.0
    while not ready.exists() and tm.monotonic() < t_end:
        tm.sleep(0.02)
    assert ready.exists(), "the wrapper never stopped its child"
    t0 = tm.monotonic()
    child.stop(timeout_s=5.0, group_grace_s=2.0)
    took = tm.monotonic() - t0
    assert not child._group_alive()    # no member left that has not exited (a zombie may wait for init)
    with pytest.raises(ProcessLookupError):
        for _ in range(250):           # and init reaps it (this machine's PID 1 takes ~1.5 s)
            os.killpg(pgid, 0)
            tm.sleep(0.02)
    os.set_blocking(r, False)
    t_end = tm.monotonic() + 5.0
    eof = False
    while tm.monotonic() < t_end:
        try:
            if os.read(r, 4096) == b"":
                eof = True
                break
        except BlockingIOError:
            tm.sleep(0.02)
    os.close(r)
    assert eof, "a process of the TCM's group still holds its stdout"
    assert took < 8.0, took
