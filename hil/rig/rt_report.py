"""The report of a real-time run (``RealtimeResult.realtime``): what the TCM's side measured, and
the run's figures (period errors, overruns, skipped ticks, lost and late frames, descheduling, TCM
silences, CPU, bus I/O), from the state a :class:`hil.rig.rt_run.RealtimeRun` holds at its end.
:mod:`hil.rig.realtime` documents the figures."""
from __future__ import annotations

import math
import os
import resource
from typing import Any

from hil.rig.rt_stats import DESCHED_BREAKS_S, SILENCE_CYCLES, TickLog, TxLog, analyse_arrivals, error_stats, histogram
from hil.rig.rt_tcm import tcm_silences
from hil.rig.runner import TICK_S


def tcm_side(run: Any, scn_hi: float) -> dict[str, Any]:
    """What the TCM's side measured, in the plant's scenario window (both on CLOCK_REALTIME):
    its frames' send times, its ticks, its CPU and frame counts, its events (into ``events``)."""
    inproc, child_stats, child = run.inproc, run.child_stats, run.child
    side: dict[str, Any] = {"tx": None, "ticklog": None, "ticks": None, "cpu": None, "frames": (0, 0, 0),
                            "rx_errors": None}
    if inproc is not None:
        side["tx"] = run.tcm_tx.window(run.wall_start, run.wall_start + scn_hi) if run.scenario else run.tcm_tx
        side["frames"] = (run.tcm_bus.sent, inproc.frames_received, inproc.receiver.errors_total)
        side["rx_errors"] = dict(inproc.receiver.errors)
    elif child_stats is not None:
        scn_real0 = run.scn_real0
        side["tx"] = TxLog.from_json(child_stats["tx"], t_offset=-scn_real0).window(0.0, scn_hi)
        side["ticklog"] = TickLog.from_json(child_stats["tick_log"], t_offset=-scn_real0)
        side["ticks"] = side["ticklog"].summary(1e-4, 0.0, scn_hi)
        side["cpu"] = child_stats["cpu_pct"]
        side["frames"] = (child_stats["frames_sent"], child_stats["frames_received"], child_stats["errors_total"])
        side["rx_errors"] = child_stats["receiver_errors"]
        for e in child_stats["events"]:
            t = child_stats["t0_real"] + e["t_local_s"] - scn_real0
            run.events.append({"t_s": round(t, 3), "node": "tcm", "kind": e["kind"], "detail": e["detail"]})
    elif child is not None:
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        side["cpu"] = round(100.0 * (ru.ru_utime + ru.ru_stime) / max(run.end_mono - run.ticker.t0, 1e-9), 1)
    return side


def realtime_report(run: Any, t0_plant: float, scn_hi: float, side: dict[str, Any]) -> dict[str, Any]:
    """The run's ``realtime`` figures (RealtimeResult.realtime)."""
    scenario, bus, tcm_bus, child_stats, child = run.scenario, run.bus, run.tcm_bus, run.child_stats, run.child
    wall_start = run.wall_start
    run.events.sort(key=lambda e: e["t_s"])
    tx_scn = run.tx.window(wall_start, wall_start + scn_hi) if scenario else run.tx
    bus_view = {}
    for fid, ts in sorted(run.arrivals.items()):
        cyc, name, sender = run.cycle_by_id[fid]
        d = analyse_arrivals(ts, cyc)
        d["sender"] = sender
        bus_view[name] = d
    per_message: dict[str, dict[str, Any]] = {}
    all_err: list[float] = []
    for src, txl in (("plant", tx_scn), ("tcm", side["tx"])):
        if txl is None:
            continue
        for name, d in txl.per_message().items():
            d["measured_by"] = f"sender ({src})"
            per_message[name] = d
            all_err.extend(txl.err[name])
    for name, d in bus_view.items():       # an external TCM: only the bus monitor measured it
        if name not in per_message and d["sender"] == "TCM":
            j = d["jitter_ms"]
            per_message[name] = {**j, "late": None, "skipped_slots": None,
                                 "measured_by": "bus monitor (fitted schedule)"}
    lost_bus = sum(d["lost"] for d in bus_view.values())
    send_errors = bus.send_errors + (tcm_bus.send_errors if tcm_bus else 0) + \
        (child_stats["bus"]["send_errors"] if child_stats else 0)
    plant_ticks = run.ticks.summary(run.physics_step, wall_start, wall_start + scn_hi) if scenario else \
        run.ticks.summary(run.physics_step)
    tcm_ticks = side["ticks"]
    late = sum(d["late"] or 0 for d in per_message.values())
    lo_w, hi_w = (0.0, scn_hi) if scenario else (-math.inf, math.inf)
    desched = [{"node": "plant", **e} for e in run.ticks.episodes(DESCHED_BREAKS_S, -wall_start)
               if lo_w - 1e-9 <= e["t_s"] <= hi_w + 1e-9]
    if side["ticklog"] is not None:
        desched += [{"node": "tcm", **e} for e in side["ticklog"].episodes(DESCHED_BREAKS_S)
                    if lo_w - 1e-9 <= e["t_s"] <= hi_w + 1e-9]
    desched.sort(key=lambda e: e["t_s"])
    quiet = tcm_silences(run.arrivals, run.cycle_by_id, desched, scenario.faults if scenario else ())

    def both(key: str) -> Any:
        return plant_ticks[key] + (tcm_ticks[key] if tcm_ticks else 0)

    return {
        "interface": run.cfg["interface"], "channel": str(run.cfg["channel"]),
        "processes": 1 if run.inproc is not None or run.tcm is None else 2,
        "tcm": "ours (in-process)" if run.inproc is not None else (child.label if child else "any on the bus"),
        "tick_ms": TICK_S * 1e3, "lead_ms": run.opts.lead_s * 1e3, "physics_step_ms": run.physics_step * 1e3,
        "end": run.reason,
        "period_error_ms": error_stats(all_err),
        "period_error_histogram": histogram(all_err),
        "per_message": per_message,
        "overruns": both("overruns"),
        "overruns_over_physics_step": both("overruns_over_physics_step"),
        "skipped_ticks": both("skipped_ticks"),
        "late_frames": late,
        "lost_frames": lost_bus + send_errors,
        # ticks a node was late by more than DESCHED_BREAKS_S off the CPU (the machine, not our
        # code): receivers may have timed out, so the run is not comparable with lockstep after it
        "descheduled": {"limit_ms": DESCHED_BREAKS_S * 1e3,
                        "max_ms": max([plant_ticks["descheduled_max_ms"]]
                                      + ([tcm_ticks["descheduled_max_ms"]] if tcm_ticks else [])),
                        "episodes": desched},
        # the TCM's frames stopped for more than SILENCE_CYCLES cycles, and why as far as the rig
        # can tell: an injected fault, a node the machine held off the CPU, or the TCM itself
        "tcm_silences": {"min_gap_cycles": SILENCE_CYCLES, "episodes": quiet},
        "send_errors": send_errors,
        "cpu_pct": {"plant": run.cpu_plant, **({"tcm": side["cpu"]} if side["cpu"] is not None else {})},
        "ticks": {"plant": plant_ticks, **({"tcm": tcm_ticks} if tcm_ticks else {})},
        "bus": bus_view,
        "receiver_errors": {"plant": dict(run.plant.receiver.errors),
                            **({"tcm": side["rx_errors"]} if side["rx_errors"] else {})},
        "bus_io": {"plant": bus.counters(), "tap": run.tap.counters(),
                   **({"tcm": child_stats["bus"]} if child_stats else {})},
        "sched": {"plant": run.notes, **({"tcm": child_stats["sched"]} if child_stats else {})},
        # our TCM as a child process: what its friction adaptation learned (an external one: absent)
        **({"tcm_adaptation": child_stats["tcm_adaptation"]}
           if child_stats and "tcm_adaptation" in child_stats else {}),
        "events": run.events,
        "startup_s": round(t0_plant, 3),
        "tcm_commanding_at_end": not run.plant.commands_lost,
        "tcm_exit_code": run.rc,
        "load_avg": {"start": run.load_start, "end": run.load_end},
        "cpus": os.cpu_count(),
    }
