"""Real-time runner: the plant and a TCM paced by the wall clock on a python-can bus.

The same ``PlantNode`` and ``TcmNode`` as the lockstep runner; only the clock and the bus differ.

Pacing. Every node runs 10 ms ticks on absolute deadlines: tick ``k`` releases its frames at
``t0 + k * 10 ms`` (no drift: a late tick never moves the next one). A tick starts ``lead`` before
its release (3 ms by default: ``hil.rig.rt_clock.LEAD_S`` says why): it drains its bus, steps its node
for time ``k * 10 ms`` (the plant integrates its physics with its fixed internal step up to that
instant), then waits for the release time (sleep, then spin the last 0.3 ms) and sends. So frames
leave at their DBC cycle times with the phase of the schedule, whatever the step costs, as long as
it fits in the lead. A tick that starts late sends as soon as it is ready; a tick more than one
period late is skipped: the next step integrates the whole gap and sends each message once, never
a burst of the missed cycles (the receivers' 3-cycle timeouts see one longer gap, not a flood).

Health counters, like a commercial HIL's:

- ``period_error_ms``: send time of every periodic frame minus its ideal time on the absolute
  schedule (p50, p99, p99.9, max), over all messages and ``per_message``; measured by the sender
  (our plant, our TCM) or, for an external TCM, from the bus monitor's receive times against a
  fitted schedule;
- ``overruns``: ticks whose step was not done by the release time (frames went out late),
  ``overrun_max_ms``, and ``skipped_ticks``;
- ``late_frames``: frames sent more than ``LATE_FRAME_S`` (1 ms) after their ideal time;
- ``lost_frames``: schedule slots with no frame on the bus (bus monitor; a sender that is gone
  for more than 0.5 s is counted as ``absent`` instead), plus send errors;
- ``cpu_pct``: user + system CPU time of each process over the run, per wall time.

They are printed live at a low rate (``status_interval_s``) and returned in ``realtime``.

Processes. ``virtual`` runs the plant and our TCM in one process (python-can's virtual bus does not
cross processes); any other interface runs our TCM as a second process (``dct-hil tcm``) or an
external TCM from a command line. The plant then waits for a TCM on the bus: it plays the rest of
the bus with the driver inputs held (pedal released) until TCM_ClutchCmd is heard and TCM_Status
reports no limp-home, and only then starts the scenario clock (t = 0 of the trace and the log).

Only ``virtual`` needs no care: for ``udp_multicast`` see :mod:`hil.rig.buses`.
"""
from __future__ import annotations

import os
import shlex
import threading
from typing import Any, Sequence


from plant.params import ParamSet, load_params
from tcm.calibration import Calibration, load_calibration
from tcm.node import TcmNode

from hil.rig.buses import BusError, NodeBus, bus_settings, describe
from hil.rig.rt_clock import (ARRIVAL_SANE_S, GcPacer, Ticker, _clock, _Cpu, arrival_times, clock_pair,
                       realtime_setup)
from hil.rig.rt_stats import (DESCHED_BREAKS_S, LATE_FRAME_S, TickLog, TxLog, analyse_arrivals, error_stats,
                       shift_agreement)
from hil.rig.runner import TICK_S, adaptation_of
from hil.rig.scenario import Scenario
from hil.rig.rt_options import RealtimeError, RealtimeResult, RtOptions, _Live
from hil.rig.rt_run import RealtimeRun

# (pacing lives in hil.rig.rt_clock, the statistics in hil.rig.rt_stats; their public names are here too)
__all__ = ["RtOptions", "Ticker", "RealtimeResult", "RealtimeError", "run_realtime", "serve_tcm",
           "realtime_setup", "analyse_arrivals", "error_stats", "format_realtime",
           "shift_agreement", "GcPacer", "arrival_times", "ARRIVAL_SANE_S", "TickLog", "TxLog",
           "DESCHED_BREAKS_S", "LATE_FRAME_S"]

# ---------------------------------------------------------------------------------------------
# the TCM as a real-time node (its own process: `dct-hil tcm`)
# ---------------------------------------------------------------------------------------------
def serve_tcm(cfg: dict[str, Any], cal: Calibration | None = None, opts: RtOptions | None = None,
              duration_s: float | None = None, stop: threading.Event | None = None) -> dict[str, Any]:
    """Run our TCM on the bus until ``duration_s`` or ``stop``; its counters (JSON-able)."""
    opts = opts or RtOptions()
    stop = stop or threading.Event()
    live = _Live("tcm", opts)
    notes = realtime_setup(opts.rt_priority, opts.cpu, opts.idle_poll)
    bus = NodeBus(cfg, "tcm")
    tcm = TcmNode(cal)
    tx, ticks = TxLog(), TickLog()
    events: list[dict[str, Any]] = []
    ticker = Ticker(TICK_S, opts.lead_s, opts.spin_s)
    live.event(f"on {describe(cfg)}; {', '.join(notes) or 'default scheduling'}; waiting for plant data")
    gcp = GcPacer().__enter__()
    cpu = _Cpu()
    mono0, real0 = clock_pair()
    ticker.start()
    real_t0 = real0 + (ticker.t0 - mono0)
    plant_ok = None
    ever_ok = False
    limp = None
    prev = None
    try:
        while not stop.is_set():
            k, skipped = ticker.wait_tick()
            wake = _clock()
            release = ticker.release_time(k)
            now = k * TICK_S
            if duration_s is not None and now > duration_s:
                break
            drained = bus.drain()
            frames = tcm.step(now, drained, arrival_times(drained, real_t0, now if prev is None else prev, now,
                                                          _clock() - ticker.t0))
            prev = now
            ready = _clock()
            if ready < release:
                ticker.wait_until(release)
            for m in frames:
                if bus.send(m):
                    tx.add(m.arbitration_id, release, _clock())
            ticks.add(release, wake - (release - ticker.lead_s), ready - wake, ready - release, skipped,
                      wake - ticker.release_time(k - skipped) if skipped else 0.0)
            live.descheduled(now, ticks)
            inp = tcm.inputs
            if inp is not None:
                ok = bool(inp.engine_valid and inp.shafts_valid)
                if ok != plant_ok:
                    kind = ("plant_back" if ever_ok else "plant_heard") if ok else "plant_lost"
                    ever_ok = ever_ok or ok
                    if ok or plant_ok is not None:
                        detail = (("engine and shaft speeds valid" if kind == "plant_heard" else
                                   "engine and shaft speeds valid again") if ok else
                                  "ECM_EngineData / HIL_ShaftSpeeds timed out: limp-home, clutches held safe")
                        events.append({"t_local_s": round(now, 3), "node": "tcm", "kind": kind, "detail": detail})
                        live.event(f"t={now:.2f} s {kind}: {detail}")
                    plant_ok = ok
                lh = bool(tcm.outputs.faults.get("LimpHome")) if tcm.outputs is not None else None
                if lh != limp and limp is not None:
                    events.append({"t_local_s": round(now, 3), "node": "tcm",
                                   "kind": "limp_home_on" if lh else "limp_home_off", "detail": ""})
                    live.event(f"t={now:.2f} s {'limp-home' if lh else 'limp-home ended'}")
                limp = lh
            gcp.tick(k)
            if live.due():
                live.status(now, tx, ticks, cpu, f", plant {'ok' if plant_ok else 'not heard'}")
    except KeyboardInterrupt:
        pass
    finally:
        gcp.__exit__()
        bus.shutdown()
    rx = tcm.receiver
    return {"node": "tcm", "pid": os.getpid(), "t0_real": real_t0, "sched": notes, "cpu_pct": cpu.pct(),
            "ticks": ticks.summary(1e-4), "tick_log": ticks.to_json(t_offset=real0 - mono0), "tx": tx.to_json(t_offset=real0 - mono0), "bus": bus.counters(),
            "frames_sent": bus.sent, "frames_received": tcm.frames_received, "errors_total": rx.errors_total,
            "receiver_errors": dict(rx.errors), "events": events,
            "plant_ok_at_end": bool(plant_ok), "limp_at_end": bool(limp),
            "tcm_adaptation": adaptation_of(tcm.controller),
            "wall_s": round(_clock() - ticker.t0, 3)}


# ---------------------------------------------------------------------------------------------
# the plant side (plus the bus monitor, the trace and the log)
# ---------------------------------------------------------------------------------------------
def run_realtime(scenario: Scenario | None, params: ParamSet | None = None, cal: Calibration | None = None,
                 cfg: dict[str, Any] | None = None, *, tcm: str | Sequence[str] | None = "auto",
                 tcm_sets: Sequence[str] = (), opts: RtOptions | None = None,
                 stop: threading.Event | None = None, duration_s: float | None = None,
                 wait_for_tcm: bool | None = None) -> RealtimeResult:
    """Run the plant in real time on ``cfg``'s bus against a TCM.

    ``tcm``: ``"auto"`` (ours: in this process on ``virtual``, else a second process),
    ``"inprocess"``, ``"process"``, an external command (argv list or a shell-like string), or
    None (none started: wait for any TCM on the bus, like ``dct-hil plant``). ``scenario`` None:
    hold the driver inputs at their defaults (lever D, stand still) for ``duration_s`` (or until
    ``stop``), without trace.
    """
    params = params or load_params()
    cal = cal or load_calibration()
    opts = opts or RtOptions()
    stop = stop or threading.Event()
    if cfg is None:
        cfg = bus_settings("virtual", f"dct-hil-rt-{os.getpid()}-{id(stop)}")
    if tcm == "auto":
        tcm = "inprocess" if cfg["interface"] == "virtual" else "process"
    if isinstance(tcm, str) and tcm not in ("inprocess", "process"):
        tcm = shlex.split(tcm)
    if cfg["interface"] == "virtual" and tcm not in ("inprocess", None):
        raise BusError("the virtual interface does not cross processes: the TCM runs in this process "
                       "(use udp_multicast or socketcan for a TCM process or an external TCM)")
    if wait_for_tcm is None:
        wait_for_tcm = scenario is not None and tcm != "inprocess"
    run = RealtimeRun(scenario, params, cal, cfg, tcm, tcm_sets, opts, stop, duration_s, wait_for_tcm)
    run.run()
    return run.result()


def format_silences(rt: dict[str, Any]) -> str | None:
    """One line on the TCM's own silences (cause ``tcm``), None if none."""
    q = rt.get("tcm_silences") or {}
    own = [e for e in q.get("episodes", []) if e["cause"] == "tcm"]
    if not own:
        return None
    worst = max(own, key=lambda e: e["gap_ms"])
    return (f"the TCM went quiet on the bus {len(own)} time(s) for more than {q['min_gap_cycles']:g} cycles "
            f"while the rig ran on time (worst: {worst['gap_ms']:.0f} ms after t={worst['t_s']:.2f} s, "
            f"{', '.join(worst['messages'])}): its frames stopped, so a failure after it may be the TCM's "
            "cycle (a stall, a restart), not its logic")


def format_realtime(rt: dict[str, Any]) -> str:
    pe = rt["period_error_ms"]
    lines = [f"real time on {rt['interface']} {rt['channel']} ({rt['processes']} process"
             f"{'es' if rt['processes'] > 1 else ''}, TCM {rt['tcm']}): period error p50 {pe['p50']} "
             f"p99 {pe['p99']} p99.9 {pe['p999']} max {pe['max']} ms; overruns {rt['overruns']} "
             f"({rt['overruns_over_physics_step']} over one physics step), skipped ticks {rt['skipped_ticks']}, "
             f"late frames {rt['late_frames']}, lost frames {rt['lost_frames']}; cpu "
             + ", ".join(f"{k} {v} %" for k, v in rt["cpu_pct"].items())
             + f"; load average {rt['load_avg']['start']} -> {rt['load_avg']['end']}"]
    lines.append(" message               p50 ms   p99 ms p99.9 ms   max ms  late  lost  by")
    for name, d in rt["per_message"].items():
        lost = rt["bus"].get(name, {}).get("lost")
        f = lambda v: "       -" if v is None else f"{v:8.3f}"   # noqa: E731
        lines.append(f" {name:20s} {f(d['p50'])} {f(d['p99'])} {f(d['p999'])} {f(d['max'])} "
                     f"{'-' if d['late'] is None else d['late']:>5} {'-' if lost is None else lost:>5}  {d['measured_by']}")
    for e in rt["events"]:
        lines.append(f" event t={e['t_s']:.2f} s {e['node']}: {e['kind']}" + (f" ({e['detail']})" if e["detail"] else ""))
    eps = rt["descheduled"]["episodes"]
    if eps:
        worst = max(eps, key=lambda e: e["desched_ms"])
        lines.append(f" warning: the machine held a node off the CPU {len(eps)} time(s) for more than "
                     f"{rt['descheduled']['limit_ms']:.0f} ms (worst: {worst['node']} {worst['desched_ms']} ms at "
                     f"t={worst['t_s']:.2f} s): its frames missed their slots and receivers may have timed out; "
                     "from there on the run is not a measure of the TCM")
    quiet = format_silences(rt)
    if quiet:
        lines.append(f" warning: {quiet}")
    for who, n in rt["sched"].items():
        for note in n:
            if "not" in note:
                lines.append(f" note: {who}: {note}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# the command line: `dct-hil run SCENARIO --realtime ...`
# ---------------------------------------------------------------------------------------------
