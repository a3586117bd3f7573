"""What a real-time run is set up with (:class:`RtOptions`, from the environment too), its live
status line, and what it gives back (:class:`RealtimeResult`, :class:`RealtimeError`)."""
from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from hil.rig.rt_clock import LEAD_S, SPIN_S, _clock, _Cpu
from hil.rig.rt_stats import DESCHED_BREAKS_S, LATE_FRAME_S, TickLog, TxLog, error_stats
from hil.rig.runner import RunResult
from plant.params import ParamSet, load_params

#: how long `run` waits for a TCM to appear on the bus (a UML kernel imports slowly)
WAIT_TCM_S = 120.0


#: how long after it is first heard a TCM may stay in limp-home before the scenario starts anyway
TCM_SETTLE_S = 20.0


class RealtimeError(Exception):
    """The real-time run cannot go on (no TCM, TCM process died before it was heard...)."""


@dataclass
class RtOptions:
    lead_s: float = LEAD_S
    spin_s: float = SPIN_S
    #: live status line every this many seconds (0: only events)
    status_interval_s: float = 2.0
    quiet: bool = False
    #: SCHED_FIFO priority (0: leave the scheduler alone)
    rt_priority: int = 0
    #: pin the plant's process (and, for run, the TCM child) to this CPU
    cpu: int | None = None
    #: hold cpu_dma_latency at 0 (see realtime_setup): CPUs poll instead of idling
    idle_poll: bool = False
    tcm_cpu: int | None = None
    wait_tcm_s: float | None = WAIT_TCM_S
    out: IO[str] | None = None

    @classmethod
    def from_env(cls, **kw) -> RtOptions:
        """Defaults, then DCT_HIL_RT_PRIORITY / DCT_HIL_PLANT_CPU / DCT_HIL_TCM_CPU, then ``kw``."""
        env = {}
        if os.environ.get("DCT_HIL_RT_PRIORITY"):
            env["rt_priority"] = int(os.environ["DCT_HIL_RT_PRIORITY"])
        if os.environ.get("DCT_HIL_PLANT_CPU"):
            env["cpu"] = int(os.environ["DCT_HIL_PLANT_CPU"])
        if os.environ.get("DCT_HIL_TCM_CPU"):
            env["tcm_cpu"] = int(os.environ["DCT_HIL_TCM_CPU"])
        if os.environ.get("DCT_HIL_IDLE_POLL", "0") not in ("", "0"):
            env["idle_poll"] = True
        env.update({k: v for k, v in kw.items() if v is not None})
        return cls(**env)

    def stream(self) -> IO[str]:
        return self.out if self.out is not None else sys.stderr


class _Live:
    """A status line every ``interval`` seconds, and event lines; never in the way of a tick."""

    def __init__(self, who: str, opts: RtOptions) -> None:
        self.who = who
        self.out = opts.stream()
        self.interval = 0.0 if opts.quiet else opts.status_interval_s
        self.next = _clock() + self.interval if self.interval > 0 else math.inf
        self.marks: dict[str, int] = {}

    def event(self, text: str) -> None:
        try:
            print(f"{self.who}: {text}", file=self.out, flush=True)
        except (OSError, ValueError):
            pass

    def descheduled(self, t_s: float, ticks: TickLog) -> None:
        """An event when the tick just logged was late off the CPU past DESCHED_BREAKS_S."""
        d = ticks.desched[-1]
        if d > DESCHED_BREAKS_S:
            self.event(f"t={t_s:.2f} s descheduled: {d * 1e3:.0f} ms late off the CPU "
                       "(the machine, not the step): frames missed their slots")

    def due(self) -> bool:
        now = _clock()
        if now < self.next:
            return False
        self.next = max(self.next + self.interval, now)
        return True

    def status(self, t_s: float, tx: TxLog, ticks: TickLog, cpu: _Cpu, extra: str = "") -> None:
        errs = []
        for name, e in tx.err.items():
            i = self.marks.get(name, 0)
            errs.extend(e[i:])
            self.marks[name] = len(e)
        i = self.marks.get("#over", 0)
        over = np.asarray(ticks.over[i:])
        self.marks["#over"] = len(ticks.over)
        s = error_stats(errs)
        late = int((np.asarray(errs) > LATE_FRAME_S).sum()) if errs else 0
        self.event(f"t={t_s:7.2f} s  period error p50 {s['p50']} p99 {s['p99']} max {s['max']} ms, "
                   f"late {late}, overruns {int((over > 0).sum())} (max {1e3 * over.max() if over.size else 0:.3f} ms), "
                   f"skipped {ticks.skipped}, cpu {cpu.pct()} %{extra}")


def _physics_step_s(params: ParamSet | None) -> float:
    try:
        return float((params or load_params())["sim.step_s"])
    except Exception:  # noqa: BLE001
        return 1e-4


def _load() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


@dataclass
class RealtimeResult(RunResult):
    realtime: dict[str, Any] = field(default_factory=dict)
