"""The plant's side of virtual time (:mod:`hil.rig.virtual_time` states the rule): one drive of a
scenario against a TCM process on a python-can bus that crosses processes, tick by tick, each tick
granted by ``HIL_SimClock`` and completed by the TCM's ``TCM_SimAck``.

As in lockstep, timestamps in the log and the trace are simulated time, and a deterministic TCM
gives the same bytes every run. The rig reads the bus through one node (the plant's): the log is
what the plant sent plus what it heard, in the order of the protocol (the plant's frames of a
tick, the clock, the TCM's frames, its ack). A TCM that does not acknowledge within
``tcm_timeout_s`` of wall time is reported and marked absent; ticks then go on without waiting
until it acknowledges again, so a dead TCM meets the plant's fail-safe in simulated time.
"""
from __future__ import annotations

import os
import shlex
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from typing import IO, Any, Sequence

import can
import numpy as np

from dbc import VIRTUAL_TIME_MESSAGES, Receiver, load_database
from plant.node import PlantNode
from plant.params import ParamSet

from hil.rig.buses import BusError, NodeBus, describe
from hil.rig.injector import FaultInjector
from hil.rig.rt_tcm import _TcmChild, tcm_command
from hil.rig.runner import FOREIGN_KINDS, TICK_S, RunResult, frame_error_counts, initial_status, trace_row
from hil.rig.scenario import Scenario
from hil.rig.virtual_time import (
    ACK_ID,
    CLOCK_ID,
    TCM_TIMEOUT_S,
    WAIT_TCM_S,
    AckCheck,
    SimClock,
    VirtualTimeError,
    ack_tick,
    handshake,
)

__all__ = ["VtOptions", "VirtualTimeResult", "run_virtual_time", "format_virtual_time"]


@dataclass
class VtOptions:
    tcm_timeout_s: float = TCM_TIMEOUT_S
    wait_tcm_s: float | None = WAIT_TCM_S
    out: IO[str] | None = None


@dataclass
class VirtualTimeResult(RunResult):
    virtual_time: dict[str, Any] = field(default_factory=dict)


def _refuse_clock_faults(scenario: Scenario | None) -> None:
    for f in scenario.faults if scenario else ():
        if f.message in VIRTUAL_TIME_MESSAGES:
            raise VirtualTimeError(f"fault {f.kind} on {f.message}: in virtual time the clock and its "
                                   "acknowledgement are the rig's protocol, not a message under test (a fault on "
                                   "them would stop time, not test the TCM)")


class VirtualTimeRun:
    """One drive in virtual time: set-up (bus, TCM process), the start-up handshake, the ticks."""

    def __init__(self, scenario: Scenario | None, params: ParamSet, cfg: dict[str, Any],
                 tcm: str | Sequence[str] | None, tcm_sets: Sequence[str], opts: VtOptions,
                 stop: threading.Event, duration_s: float | None) -> None:
        _refuse_clock_faults(scenario)
        if cfg["interface"] == "virtual":
            raise BusError("virtual time runs the TCM as a process: the virtual interface does not cross "
                           "processes (use udp_multicast or socketcan)")
        self.scenario, self.cfg, self.opts, self.stop = scenario, cfg, opts, stop
        self.out = opts.out if opts.out is not None else sys.stderr
        db = load_database()
        self.tcm_cyclic = {m.frame_id: m.name for m in db.messages if "TCM" in m.senders and m.cycle_time}
        self.status_id = db.get_message_by_name("TCM_Status").frame_id
        self.plant = PlantNode(params, scenario, ambient_c=scenario.ambient_c) if scenario else PlantNode(params)
        # simulated time 0 is the acknowledged start-up tick: the plant's frames start in tick 1
        self.plant.t_last_s = 0.0
        for sch in self.plant.schedule.values():
            sch.next_ms = int(round(TICK_S * 1000))
        self.injector = FaultInjector(scenario.faults if scenario else [])
        self.monitor = Receiver(db, messages=("TCM_Status",))
        self.no_status = initial_status(scenario) if scenario else {}
        if scenario is not None:
            self.n_ticks = int(round(scenario.duration_s / TICK_S))
        else:
            self.n_ticks = int(round(duration_s / TICK_S)) if duration_s is not None else None
        self.clock = SimClock()
        self.acks = AckCheck()
        self.rows: list[tuple] = []
        self.log: list[can.Message] = []
        self.pending: list[can.Message] = []
        self.missed: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self.wall_ticks: list[float] = []
        #: wall time summed over the ticks: plant step, sending (plant frames and clock), awaiting the ack
        self.split = [0.0, 0.0, 0.0]
        self.absent_ticks = 0
        self.pre_start_dropped = 0
        self.present = True
        self.reason = "duration"
        self.child: _TcmChild | None = None
        self.stats_file: str | None = None
        self.bus = NodeBus(cfg, "plant")
        try:
            if tcm == "process":
                fd, self.stats_file = tempfile.mkstemp(prefix="dct-hil-tcm-vt-", suffix=".json")
                os.close(fd)
                self.child = _TcmChild(tcm_command(cfg, self.stats_file, tcm_sets, virtual_time=True), cfg,
                                       self.stats_file, None, "ours (process)")
            elif tcm is not None:
                argv = shlex.split(tcm) if isinstance(tcm, str) else list(tcm)
                self.child = _TcmChild(argv, cfg, None, None, "external: " + shlex.join(argv))
        except BaseException:
            self.bus.shutdown()
            raise
        self.label = self.child.label if self.child else "on the bus"
        self.socketcan = cfg["interface"] == "socketcan"

    def say(self, text: str) -> None:
        try:
            print(f"plant: {text}", file=self.out, flush=True)
        except (OSError, ValueError):
            pass

    def _event(self, t_s: float, kind: str, detail: str = "") -> None:
        self.events.append({"t_s": round(t_s, 3), "node": "rig", "kind": kind, "detail": detail})
        self.say(f"t={t_s:.2f} s {kind}" + (f": {detail}" if detail else ""))

    def _logged(self, m: can.Message, t_s: float) -> can.Message:
        m.timestamp = t_s
        if not self.socketcan:
            m.channel = None        # the log's channel is the writer's, not a node's tag
        self.log.append(m)
        return m

    def _child_gone(self) -> bool:
        return self.child is not None and self.child.poll() is not None

    # -- start-up ---------------------------------------------------------------------------------

    def handshake(self) -> float:
        """Repeat HIL_SimClock(0) until TCM_SimAck(0) (:func:`hil.rig.virtual_time.handshake`);
        the wall time it took."""
        self.say(f"virtual time on {describe(self.cfg)}; TCM {self.label}"
                 + (f": pid {self.child.proc.pid}" if self.child else "") + "; waiting for TCM_SimAck(0)")
        wall, (clock0, ack0), self.pre_start_dropped = handshake(
            self.bus, self.clock, self.acks, (self.child.poll if self.child else lambda: None), self.stop,
            self.opts.wait_tcm_s)
        self._logged(clock0, 0.0)
        self._logged(ack0, 0.0)
        return wall

    # -- one tick ---------------------------------------------------------------------------------

    def _take(self, m: can.Message, n: int, t_s: float) -> bool:
        """A frame heard in tick ``n``: True when it is the ack of ``n``."""
        if m.arbitration_id == ACK_ID and not m.is_extended_id:
            self._logged(m, t_s)
            return self.acks.feed(m, n) == n
        if m.arbitration_id == CLOCK_ID and not m.is_extended_id:
            return False           # another rig on the channel: not ours to log or apply
        self.pending.append(self._logged(m, t_s))
        if m.arbitration_id == self.status_id:      # the rig reads TCM_Status as any receiver would
            self.monitor.feed(m, t_s)
        return False

    def _await_ack(self, n: int, t_s: float) -> None:
        if not self.present:
            acked = False
            for m in self.bus.drain():
                acked = self._take(m, n, t_s) or acked
                if m.arbitration_id == ACK_ID and not self.present:
                    self.present = True
                    self._event(t_s, "tcm_back", f"the TCM acknowledges again (tick {ack_tick(m)})")
            if not self.present or not acked:
                self.absent_ticks += 1
            return
        started = time.perf_counter()
        end = started + self.opts.tcm_timeout_s
        heard = set()
        while True:
            left = end - time.perf_counter()
            # in slices: a TCM process that exits while the rig waits is noticed within 0.1 s
            m = self.bus.recv(min(left, 0.1)) if left > 0 else None
            if m is None:
                if left <= 0:
                    break
                if self._child_gone():
                    end = min(end, time.perf_counter() + 0.05)
                continue
            heard.add(m.arbitration_id)
            if self._take(m, n, t_s):
                return
            if self._child_gone():          # what it sent before it died is drained, not waited for
                end = min(end, time.perf_counter() + 0.05)
        missing = ["TCM_SimAck"] + [name for fid, name in sorted(self.tcm_cyclic.items()) if fid not in heard]
        gone = self._child_gone()
        self.missed.append({"tick": n, "t_s": round(t_s, 3), "missing": missing,
                            "waited_s": round(time.perf_counter() - started, 3),
                            "tcm_process_exited": gone})
        self.present = False
        self.absent_ticks += 1
        why = f"the TCM process exited (code {self.child.rc})" if gone else \
            f"no TCM_SimAck({n}) within {self.opts.tcm_timeout_s:g} s"
        self._event(t_s, "tcm_absent", f"{why}; missing {', '.join(missing)}; ticks go on without waiting")

    def tick(self, n: int) -> None:
        t_s = n * TICK_S
        frames_in, self.pending = self.pending, []
        faults = self.scenario is not None and self.injector.faults
        if faults:
            frames_in = self.injector.apply(frames_in, t_s)   # the TCM's messages hit on arrival at the plant
        w0 = time.perf_counter()
        out = self.plant.step(t_s, frames_in)
        if faults:
            out = self.injector.apply(out, t_s)
        w1 = time.perf_counter()
        bus = self.bus
        for m in out:
            bus.send(m)
            self._logged(m, t_s)
        clock = self.clock.frame(n)
        bus.send(clock)
        self._logged(clock, t_s)
        w2 = time.perf_counter()
        self._await_ack(n, t_s)
        split = self.split
        split[0] += w1 - w0
        split[1] += w2 - w1
        split[2] += time.perf_counter() - w2

    def status(self, n: int) -> dict[str, Any]:
        """TCM_Status as the bus says it after tick ``n`` (as in lockstep: unknown while not heard)."""
        st = self.monitor.value("TCM_Status", n * TICK_S)
        return st if st is not None else self.no_status

    # -- the drive --------------------------------------------------------------------------------

    def run(self) -> None:
        try:
            self.handshake_s = self.handshake()
            self.say(f"TCM acknowledged tick 0 after {self.handshake_s:.2f} s; "
                     + (f"scenario {self.scenario.name} ({self.scenario.duration_s} s)" if self.scenario else "running"))
            wall0 = time.perf_counter()
            if self.scenario is not None:
                self.rows.append(trace_row(0.0, self.plant, self.status(0), first=True))
            stopped_after = self.scenario.end_when_stopped_after_s if self.scenario else None
            n = 0
            while not self.stop.is_set():
                if self.n_ticks is not None and n >= self.n_ticks:
                    break
                n += 1
                w = time.perf_counter()
                self.tick(n)
                t_s = n * TICK_S
                if self.scenario is not None:
                    self.rows.append(trace_row(t_s, self.plant, self.status(n)))
                self.wall_ticks.append(time.perf_counter() - w)
                if stopped_after is not None and t_s > stopped_after and abs(self.plant.powertrain.v_vehicle_m_s) < 0.05:
                    break
            else:
                self.reason = "stopped"
            self.n_run = n
            self.wall_s = time.perf_counter() - wall0
        finally:
            self.bus.shutdown()
            self.rc = self.child.stop() if self.child is not None else None
            self.child_stats = self.child.stats() if self.child is not None else None
            if self.stats_file:
                try:
                    os.unlink(self.stats_file)
                except OSError:
                    pass

    def report(self) -> dict[str, Any]:
        w = np.asarray(self.wall_ticks) * 1e3
        sim_s = self.n_run * TICK_S
        cs = self.child_stats or {}
        return {
            "interface": self.cfg["interface"], "channel": str(self.cfg["channel"]), "tcm": self.label,
            "ticks": self.n_run + 1, "end": self.reason, "tcm_timeout_s": self.opts.tcm_timeout_s,
            "handshake_s": round(self.handshake_s, 3),
            "acks_missed": self.missed, "tcm_absent_ticks": self.absent_ticks,
            "protocol_errors": {**self.acks.summary(), "frames_before_start_dropped": self.pre_start_dropped,
                                "tcm_clock_e2e_errors": cs.get("clock_e2e_errors")},
            "wall_per_tick_ms": {"p50": round(float(np.percentile(w, 50)), 3) if w.size else None,
                                 "p99": round(float(np.percentile(w, 99)), 3) if w.size else None,
                                 "max": round(float(w.max()), 3) if w.size else None},
            "wall_s": round(self.wall_s, 3),
            # where a tick's wall time goes on the rig's side (mean per tick); await_ack is the TCM's
            # cycle plus both ways on the bus, the rest is the trace and the log
            "wall_split_ms": {k: round(1e3 * v / max(self.n_run, 1), 4) for k, v in
                              zip(("plant_step", "send", "await_ack"), self.split)},
            "tcm_split_ms": cs.get("split_ms"),
            "realtime_factor": round(sim_s / self.wall_s, 1) if self.wall_s > 0 else None,
            "tcm_process": None if self.child is None else {"rc": self.rc, "ticks_run": cs.get("ticks"),
                                                            "clock_repeats_ignored": cs.get("clock_repeats_ignored")},
            "tcm_adaptation": cs.get("tcm_adaptation"),
            "events": self.events,
        }

    def result(self) -> VirtualTimeResult:
        vt = self.report()
        plant = self.plant
        cs = self.child_stats or {}
        by_kind = frame_error_counts(plant.receiver)
        for kind, n in (cs.get("receiver_errors") or {}).items():
            by_kind[kind] = by_kind.get(kind, 0) + int(n)
        foreign = sum(by_kind.get(k, 0) for k in FOREIGN_KINDS)
        errors = plant.receiver.errors_total + int(cs.get("errors_total") or 0) - foreign
        from hil.rig.runner import TRACE_COLUMNS
        if self.scenario is not None and not self.rows:
            raise VirtualTimeError(f"the scenario never started ({self.reason})")
        columns = zip(*self.rows) if self.rows else ((),) * len(TRACE_COLUMNS)
        trace = {c: np.asarray(v) for c, v in zip(TRACE_COLUMNS, columns)}
        received = plant.frames_received + int(cs.get("frames_received") or 0)
        return VirtualTimeResult(self.scenario, trace, plant, None, len(self.log), received, errors,
                                 self.wall_s, self.log, self.injector.events, by_kind, virtual_time=vt)


def run_virtual_time(scenario: Scenario | None, params: ParamSet, cfg: dict[str, Any], *,
                     tcm: str | Sequence[str] | None = "process", tcm_sets: Sequence[str] = (),
                     opts: VtOptions | None = None, stop: threading.Event | None = None,
                     duration_s: float | None = None) -> VirtualTimeResult:
    """Drive ``scenario`` in virtual time on ``cfg``'s bus. ``tcm``: ``"process"`` (ours, as
    ``dct-hil tcm --virtual-time``), an external command (argv list or a shell-like string), or
    None (none started: a TCM already on the bus, ``dct-hil plant --virtual-time``)."""
    run = VirtualTimeRun(scenario, params, cfg, tcm, tcm_sets, opts or VtOptions(), stop or threading.Event(),
                         duration_s)
    run.run()
    return run.result()


def format_virtual_time(vt: dict[str, Any]) -> str:
    w = vt["wall_per_tick_ms"]
    pe = vt["protocol_errors"]
    lines = [f"virtual time on {vt['interface']} {vt['channel']} (TCM {vt['tcm']}): {vt['ticks']} ticks in "
             f"{vt['wall_s']} s ({vt['realtime_factor']}x real time), wall per tick p50 {w['p50']} p99 {w['p99']} "
             f"max {w['max']} ms; acknowledgements missed {len(vt['acks_missed'])}, ticks without the TCM "
             f"{vt['tcm_absent_ticks']}"]
    errs = pe["ack_e2e_errors"]
    if errs or pe["acks_of_other_ticks"] or pe["short_acks"]:
        lines.append(f" warning: protocol errors: TCM_SimAck E2E {errs or 'none'}, acks of another tick "
                     f"{pe['acks_of_other_ticks']} (first {pe['first_ack_of_other_tick']}), short acks {pe['short_acks']}")
    for m in vt["acks_missed"][:5]:
        lines.append(f" warning: tick {m['tick']} (t={m['t_s']:.2f} s): missing {', '.join(m['missing'])}"
                     + (" (the TCM process had exited)" if m["tcm_process_exited"] else ""))
    return "\n".join(lines)
