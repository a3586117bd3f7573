"""One run of :func:`hil.rig.realtime.run_realtime`, the plant's side: its set-up (the buses, the TCM in
this process, a second one or an external command), its 10 ms tick (the plant's step and frames,
the in-process TCM's, the bus monitor, the TCM's presence and the scenario's start, the trace) and
the result it hands back (its report's figures are :mod:`hil.rig.rt_report`'s).
:mod:`hil.rig.realtime` documents the pacing and the figures.
"""
from __future__ import annotations

import dataclasses
import math
import os
import shlex
import tempfile
import threading
from typing import Any, Sequence

import numpy as np

from dbc import Receiver, load_database
from dbc.enums import Lever
from plant.node import DriverInputs, PlantNode
from plant.params import ParamSet
from tcm.calibration import Calibration
from tcm.node import TcmNode

from hil.rig.buses import NodeBus, describe
from hil.rig.injector import FaultInjector
from hil.rig.rt_report import realtime_report, tcm_side
from hil.rig.rt_options import TCM_SETTLE_S, RealtimeError, RealtimeResult, RtOptions, _Live, _load, _physics_step_s
from hil.rig.rt_tcm import _tcm_status, _TcmChild, tcm_command
from hil.rig.rt_clock import GcPacer, Ticker, _clock, _Cpu, arrival_times, clock_pair, realtime_setup
from hil.rig.rt_stats import TickLog, TxLog
from hil.rig.runner import FOREIGN_KINDS, TICK_S, TRACE_COLUMNS, frame_error_counts, initial_status, trace_row
from hil.rig.scenario import Scenario


class RealtimeRun:
    """One run of :func:`run_realtime`: its set-up (buses, the TCM), its 10 ms tick (the plant's
    step, the in-process TCM's, the bus monitor, the TCM's presence, the trace) and its report."""

    def __init__(self, scenario: Scenario | None, params: ParamSet, cal: Calibration, cfg: dict[str, Any],
                 tcm: str | Sequence[str] | None, tcm_sets: Sequence[str], opts: RtOptions,
                 stop: threading.Event, duration_s: float | None, wait_for_tcm: bool) -> None:
        self.scenario, self.cfg, self.tcm, self.opts, self.stop = scenario, cfg, tcm, opts, stop
        self.duration_s = duration_s
        self.live = _Live("plant", opts)
        db = load_database()
        self.cycle_by_id = {m.frame_id: ((m.cycle_time or 0) / 1000.0, m.name, m.senders[0] if m.senders else "")
                            for m in db.messages}
        self.physics_step = _physics_step_s(params)
        if scenario is not None:
            self.held = dataclasses.replace(scenario(0.0), app=0.0, tip_up=False, tip_down=False)
        else:
            self.held = DriverInputs(lever=Lever.D)
        #: plant time of the scenario's t = 0 (None: waiting for a TCM)
        self.t_start: float | None = None if wait_for_tcm or scenario is None else 0.0
        self.plant = PlantNode(params, self._driver, ambient_c=scenario.ambient_c if scenario else 20.0)
        self.injector = FaultInjector(scenario.faults if scenario else [])
        self.notes = realtime_setup(opts.rt_priority, opts.cpu, opts.idle_poll)
        self.child: _TcmChild | None = None
        self.stats_file: str | None = None
        self.inproc: TcmNode | None = None
        self.tcm_bus: NodeBus | None = None
        self.buses: list[NodeBus] = []
        try:
            self.bus = NodeBus(cfg, "plant")
            self.buses.append(self.bus)
            self.tap = NodeBus(cfg, "tap")
            self.buses.append(self.tap)
            self._start_tcm(cal, tcm_sets)
        except BaseException:
            for b in self.buses:
                b.shutdown()
            raise

        self.tx = TxLog(db)
        self.tcm_tx = TxLog(db)
        self.ticks = TickLog()
        self.ticker = Ticker(TICK_S, opts.lead_s, opts.spin_s)
        self.rows: dict[str, list] = {c: [] for c in TRACE_COLUMNS}
        self.log: list = []
        self.arrivals: dict[int, list[float]] = {}
        self.no_status = initial_status(scenario) if scenario else {}
        self.monitor = Receiver(db, messages=("TCM_Status",))
        self.events: list[dict[str, Any]] = []
        self.n_events = 0
        self.stopped_after = scenario.end_when_stopped_after_s if scenario else None
        self.first_heard: float | None = None
        self.wait_note_at = 5.0
        self.tcm_present = False
        self.reason = "duration"
        self.k_start: int | None = None
        self.scn_real0: float | None = None
        self.wall_start: float | None = None
        self.prev: float | None = None
        self.tap_prev: float | None = None
        self.rc: int | None = None
        self.child_stats: dict[str, Any] | None = None

    def _driver(self, t: float) -> DriverInputs:
        t0 = self.t_start
        if self.scenario is None or t0 is None or t < t0 - 1e-9:
            return self.held
        return self.scenario(t - t0)

    def _start_tcm(self, cal: Calibration, tcm_sets: Sequence[str]) -> None:
        tcm, cfg, opts = self.tcm, self.cfg, self.opts
        if tcm == "inprocess":
            self.tcm_bus = NodeBus(cfg, "tcm")
            self.buses.append(self.tcm_bus)
            self.inproc = TcmNode(cal)
        elif tcm == "process":
            fd, self.stats_file = tempfile.mkstemp(prefix="dct-hil-tcm-", suffix=".json")
            os.close(fd)
            self.child = _TcmChild(tcm_command(cfg, self.stats_file, tcm_sets, opts.lead_s), cfg, self.stats_file,
                                   opts.tcm_cpu, "ours (process)")
        elif tcm is not None:
            self.child = _TcmChild(list(tcm), cfg, None, opts.tcm_cpu, "external: " + shlex.join(list(tcm)))

    # -- the run ---------------------------------------------------------------------------------

    def run(self) -> None:
        child, scenario = self.child, self.scenario
        self.live.event(f"on {describe(self.cfg)}; {', '.join(self.notes) or 'default scheduling'}"
                        + (f"; TCM {child.label}: pid {child.proc.pid}" if child else "")
                        + ("; waiting for a TCM on the bus" if self.t_start is None and scenario else ""))
        self.load_start = _load()
        gcp = GcPacer().__enter__()
        self.cpu = _Cpu()
        mono0, real0 = clock_pair()
        self.ticker.start()
        self.real_of = real0 - mono0                 # realtime = monotonic + real_of
        try:
            while not self.stop.is_set():
                k, skipped = self.ticker.wait_tick()
                if not self._tick(k, skipped):
                    break
                gcp.tick(k)
            else:
                self.reason = "stopped"
        except KeyboardInterrupt:
            self.reason = "interrupted"
        finally:
            gcp.__exit__()
            self.end_mono = _clock()
            for b in self.buses:
                b.shutdown()
            self.rc = child.stop() if child is not None else None
        self.load_end = _load()
        self.cpu_plant = self.cpu.pct()
        self.child_stats = child.stats() if child is not None else None
        if self.stats_file:
            try:
                os.unlink(self.stats_file)
            except OSError:
                pass

    def _tick(self, k: int, skipped: int) -> bool:
        """Tick ``k``: the nodes' steps and frames, then what the rig watches; False ends the run."""
        ticker = self.ticker
        wake = _clock()
        release = ticker.release_time(k)
        now = k * TICK_S
        t0 = self.t_start
        running = self.scenario is not None and t0 is not None and now >= t0 - 1e-9
        scn_t = now - t0 if running else None
        if running and self.k_start is None:
            self.k_start = k
            self.scn_real0 = release + self.real_of
            self.wall_start = release
        ready = self._step_nodes(now, release, scn_t)
        over = ready - release
        self.ticks.add(release, wake - (release - ticker.lead_s), ready - wake, over, skipped,
                       wake - ticker.release_time(k - skipped) if skipped else 0.0)
        self.live.descheduled(now, self.ticks)
        self._watch_bus(now, running)
        self._watch_tcm(now)
        self._report_plant_events()
        if running:
            if not self._trace(k, now, scn_t):
                return False
        elif self.scenario is None and self.duration_s is not None and now >= self.duration_s:
            return False
        if self.live.due():
            where = f"{scn_t:.2f} s of {self.scenario.name}" if running else f"{now:.2f} s"
            self.live.status(scn_t if running else now, self.tx, self.ticks, self.cpu,
                             f", TCM {'ok' if self.tcm_present else 'not heard'} ({where})")
        return True

    def _step_nodes(self, now: float, release: float, scn_t: float | None) -> float:
        """The plant's step on the frames it received, its frames sent at ``release``; then the
        in-process TCM's. Returns the time the plant's frames were ready."""
        ticker, bus, injector, real_of = self.ticker, self.bus, self.injector, self.real_of
        faults = scn_t is not None and injector.faults
        frames_in = bus.drain()
        drained = _clock() - ticker.t0
        if faults and self.inproc is None:
            # a TCM in another process: its messages' faults hit them on arrival at the plant
            frames_in = injector.apply(frames_in, scn_t)
        prev = now if self.prev is None else self.prev
        out = self.plant.step(now, frames_in, arrival_times(frames_in, real_of + ticker.t0, prev, now, drained))
        if faults:
            out = injector.apply(out, scn_t)
        ready = _clock()
        if ready < release:
            ticker.wait_until(release)
        for m in out:
            if bus.send(m):
                self.tx.add(m.arbitration_id, release, _clock())
        if self.inproc is not None:
            tcm_bus = self.tcm_bus
            tin = tcm_bus.drain()
            tout = self.inproc.step(now, tin, arrival_times(tin, real_of + ticker.t0, prev, now,
                                                            _clock() - ticker.t0))
            if faults:
                tout = injector.apply(tout, scn_t)
            for m in tout:
                if tcm_bus.send(m):
                    self.tcm_tx.add(m.arbitration_id, release, _clock())
        self.prev = now
        return ready

    def _watch_bus(self, now: float, running: bool) -> None:
        """The bus monitor: TCM_Status as any receiver reads it; in the scenario, the log and the
        periodic frames' arrival times."""
        tapped = self.tap.drain()
        tap_rx = arrival_times(tapped, self.real_of + self.ticker.t0, now if self.tap_prev is None else self.tap_prev,
                               now, _clock() - self.ticker.t0)
        self.tap_prev = now
        scn_real0, socketcan = self.scn_real0, self.cfg["interface"] == "socketcan"
        for m, t_rx in zip(tapped, tap_rx):
            self.monitor.feed(m, t_rx)
            if running and m.timestamp >= scn_real0:
                m.timestamp = m.timestamp - scn_real0
                if not socketcan:
                    m.channel = None        # the log's channel is the writer's, not our tag
                self.log.append(m)
                if self.cycle_by_id.get(m.arbitration_id, (0,))[0]:
                    self.arrivals.setdefault(m.arbitration_id, []).append(m.timestamp)

    def _event(self, now: float, node: str, kind: str, detail: str = "") -> None:
        self.events.append({"t_plant_s": round(now, 3), "node": node, "kind": kind, "detail": detail})

    def _watch_tcm(self, now: float) -> None:
        """Whether a TCM commands the plant; the scenario's start once it does (and has left
        limp-home, or has had TCM_SETTLE_S); a TCM process that exited."""
        scenario, cfg, live = self.scenario, self.cfg, self.live
        heard, healthy = _tcm_status(self.plant, now)
        if heard and self.first_heard is None:
            self.first_heard = now
            live.event(f"TCM heard on the bus after {now:.2f} s")
            self._event(now, "plant", "tcm_heard")
        self.tcm_present = heard
        if scenario is not None and self.t_start is None:
            first_heard = self.first_heard
            settle = first_heard is not None and now - first_heard >= TCM_SETTLE_S
            if healthy or settle:
                self.t_start = now + TICK_S
                detail = "" if healthy else f"TCM still in limp-home {TCM_SETTLE_S} s after it was heard"
                self._event(now, "plant", "scenario_start", detail)
                live.event(f"scenario {scenario.name} starts ({scenario.duration_s} s)"
                           + (f": {detail}" if detail else ""))
            elif self.opts.wait_tcm_s is not None and now > self.opts.wait_tcm_s:
                raise RealtimeError(f"no TCM heard on {describe(cfg)} within {self.opts.wait_tcm_s:.0f} s"
                                    if first_heard is None else
                                    f"the TCM on {describe(cfg)} never left limp-home")
            elif first_heard is None and now >= self.wait_note_at:
                live.event(f"still waiting for a TCM on {describe(cfg)} ({now:.0f} s)")
                self.wait_note_at += 10.0
        child = self.child
        if child is not None and child.poll() is not None and child.rc is not None and "exited" not in child.label:
            child.label += f" (exited with {child.rc})"
            self._event(now, "rig", "tcm_process_exited", f"rc {child.rc}")
            live.event(f"the TCM process exited with code {child.rc}")
            if self.t_start is None and self.first_heard is None:
                raise RealtimeError(f"the TCM process exited with code {child.rc} before it was heard on the bus")

    def _report_plant_events(self) -> None:
        events = self.plant.events
        while self.n_events < len(events):
            e = events[self.n_events]
            self.n_events += 1
            when = f"t={e.t_s - self.t_start:.2f} s" if self.t_start is not None else f"startup +{e.t_s:.2f} s"
            self.live.event(f"{when} {e.kind}" + (f": {e.detail}" if e.detail else ""))

    def _trace(self, k: int, now: float, scn_t: float) -> bool:
        """The trace row of scenario time ``scn_t``; False once the scenario is over."""
        # what the bus says now (timed out or E2E-invalid: unknown, as in the lockstep trace)
        st = self.monitor.value("TCM_Status", now)
        row = trace_row(scn_t, self.plant, st if st is not None else self.no_status, first=k == self.k_start)
        rows = self.rows
        for c, v in zip(TRACE_COLUMNS, row):
            rows[c].append(v)
        if scn_t >= self.scenario.duration_s - 1e-9:
            return False
        return not (self.stopped_after is not None and scn_t > self.stopped_after
                    and abs(self.plant.powertrain.v_vehicle_m_s) < 0.05)

    def _timeline(self) -> float:
        """Events moved to scenario time (the plant's before its start belong to the startup);
        the plant time of the scenario's start."""
        if self.wall_start is None:
            self.wall_start = self.ticker.t0
            self.scn_real0 = self.ticker.t0 + self.real_of
            self.k_start = 0
            self.t_start = 0.0 if self.t_start is None else self.t_start
        t0_plant = self.t_start or 0.0
        plant, events = self.plant, self.events
        startup_events = [e for e in plant.events if e.t_s < t0_plant - 1e-9]
        plant.events[:] = [dataclasses.replace(e, t_s=round(e.t_s - t0_plant, 6)) for e in plant.events
                           if e.t_s >= t0_plant - 1e-9]
        for e in events:
            e["t_s"] = round(e.pop("t_plant_s") - t0_plant, 3)
        for e in startup_events:
            events.append({"t_s": round(e.t_s - t0_plant, 3), "node": "plant", "kind": e.kind, "detail": e.detail})
        return t0_plant

    def result(self) -> RealtimeResult:
        t0_plant = self._timeline()
        wall = self.end_mono - self.wall_start
        rows, plant, bus, scenario = self.rows, self.plant, self.bus, self.scenario
        # the scenario time of the last row: with ticks skipped there are fewer rows than ticks, and
        # a window of (rows - 1) ticks would cut the last ones off every figure
        scn_hi = rows["t_s"][-1] if rows["t_s"] else math.inf
        side = tcm_side(self, scn_hi)
        rt = realtime_report(self, t0_plant, scn_hi, side)
        if scenario is None:
            return RealtimeResult(None, {}, plant, self.inproc, bus.sent, plant.frames_received,
                                  plant.receiver.errors_total, wall, self.log, self.injector.events, realtime=rt)
        if not rows["t_s"]:
            raise RealtimeError(f"the scenario never started ({self.reason})")
        trace = {c: np.asarray(v) for c, v in rows.items()}
        tcm_frames = side["frames"]
        sent = bus.sent + tcm_frames[0]
        received = plant.frames_received + tcm_frames[1]
        # by kind as the lockstep counts them: frames with unknown ids (a flood) are no contract error;
        # an external TCM reports no kinds, only its total
        by_kind = frame_error_counts(plant.receiver)
        for kind, n in (side["rx_errors"] or {}).items():
            by_kind[kind] = by_kind.get(kind, 0) + int(n)
        foreign = sum(by_kind.get(k, 0) for k in FOREIGN_KINDS)
        errors = plant.receiver.errors_total + tcm_frames[2] - foreign
        return RealtimeResult(scenario, trace, plant, self.inproc, sent, received, errors, wall, self.log,
                              self.injector.events, by_kind, realtime=rt)
