"""Real-time runner: the plant and a TCM paced by the wall clock on a python-can bus.

The same ``PlantNode`` and ``TcmNode`` as the lockstep runner; only the clock and the bus differ.

Pacing. Every node runs 10 ms ticks on absolute deadlines: tick ``k`` releases its frames at
``t0 + k * 10 ms`` (no drift: a late tick never moves the next one). A tick starts ``lead`` before
its release (3 ms by default: ``hil.rt_clock.LEAD_S`` says why): it drains its bus, steps its node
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

Only ``virtual`` needs no care: for ``udp_multicast`` see :mod:`hil.buses`.
"""
from __future__ import annotations

import json
import math
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Sequence

import numpy as np

from plant.node import PlantNode
from plant.params import ParamSet, load_params
from tcm.calibration import Calibration, load_calibration
from tcm.node import TcmNode

from .buses import BusError, NodeBus, bus_settings, describe
from .rt_clock import (ARRIVAL_SANE_S, LEAD_S, SPIN_S, GcPacer, Ticker, _clock, _Cpu, arrival_times, clock_pair,
                       lead_s_from_ms, realtime_setup)
from .rt_stats import (DESCHED_BREAKS_S, LATE_FRAME_S, TickLog, TxLog, analyse_arrivals, error_stats,
                       shift_agreement, silence_episodes, stalls_explaining)
from .runner import TICK_S, RunResult, adaptation_of
from .scenario import Scenario

# (pacing lives in hil.rt_clock, the statistics in hil.rt_stats; their public names are here too)
__all__ = ["RtOptions", "Ticker", "RealtimeResult", "RealtimeError", "run_realtime", "serve_tcm",
           "realtime_setup", "analyse_arrivals", "error_stats", "format_realtime", "run_from_args",
           "shift_agreement", "GcPacer", "arrival_times", "ARRIVAL_SANE_S", "TickLog", "TxLog",
           "DESCHED_BREAKS_S", "LATE_FRAME_S"]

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
@dataclass
class RealtimeResult(RunResult):
    realtime: dict[str, Any] = field(default_factory=dict)


class _TcmChild:
    """Our TCM (`python -m hil tcm`) or an external command, as a child process."""

    def __init__(self, argv: Sequence[str], cfg: dict[str, Any], stats_path: str | None, cpu: int | None,
                 label: str) -> None:
        env = dict(os.environ)
        env["CAN_INTERFACE"] = str(cfg["interface"])
        env["CAN_CHANNEL"] = str(cfg["channel"])
        if cfg.get("bitrate"):
            env["CAN_BITRATE"] = str(cfg["bitrate"])
        if cpu is not None:
            env["DCT_HIL_TCM_CPU"] = str(cpu)
        env.pop("DCT_HIL_PLANT_CPU", None)
        self.label = label
        self.stats_path = stats_path
        self.argv = list(argv)
        try:
            self.proc = subprocess.Popen(self.argv, env=env, stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError as e:
            raise RealtimeError(f"cannot start the TCM {shlex.join(self.argv)}: {e}") from None
        self.rc: int | None = None

    def poll(self) -> int | None:
        if self.rc is None:
            self.rc = self.proc.poll()
        return self.rc

    def _signal_group(self, sig: int) -> bool:
        """Send ``sig`` to the child's process group; False when no process of it is left."""
        try:
            os.killpg(self.proc.pid, sig)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    def _group_alive(self) -> bool:
        """Whether a process of the child's group is left that has not exited. An orphaned member
        that exited stays a zombie until init reaps it, and a zombie still answers signal 0: on
        this machine PID 1 reaps them ~1.5 s late, and stop() waited for that. A zombie holds no
        file (its stdout is closed), so it counts as gone; without /proc, any answer counts."""
        if not self._signal_group(0):
            return False
        try:
            entries = os.listdir("/proc")
        except OSError:
            return True
        pgid = self.proc.pid
        for name in entries:
            if not name.isdigit():
                continue
            try:
                with open(f"/proc/{name}/stat", encoding="ascii", errors="replace") as f:
                    fields = f.read().rsplit(")", 1)[1].split()     # after "pid (comm)"
            except (OSError, IndexError):
                continue
            if len(fields) > 2 and fields[2] == str(pgid) and fields[0] != "Z":
                return True
        return False

    def stop(self, timeout_s: float = 20.0, group_grace_s: float = 2.0) -> int | None:
        """SIGTERM to the child's whole process group, SIGKILL after ``timeout_s``; then whatever
        of the group outlived the child (a TCM under a wrapper shell) gets ``group_grace_s`` and
        SIGKILL. Every SIGTERM goes with a SIGCONT: a member held by SIGSTOP (a firmware stalled
        on purpose, a debugger) acts on it only once resumed. Left behind, such a member kept the
        rig's inherited stdout open, so a caller reading it until EOF waited for ever."""
        if self.poll() is None:
            for sig, wait in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 5.0)):
                self._signal_group(sig)
                if sig == signal.SIGTERM:
                    self._signal_group(signal.SIGCONT)
                try:
                    self.rc = self.proc.wait(wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
        if self._signal_group(signal.SIGTERM):      # members left: the leader is gone already
            self._signal_group(signal.SIGCONT)
            end = time.monotonic() + group_grace_s
            while time.monotonic() < end and self._group_alive():
                time.sleep(0.02)
            self._signal_group(signal.SIGKILL)
        return self.rc

    def stats(self) -> dict[str, Any] | None:
        if not self.stats_path:
            return None
        try:
            return json.loads(Path(self.stats_path).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None


def tcm_command(cfg: dict[str, Any], stats_path: str, tcm_sets: Sequence[str] = (), lead_s: float | None = None) -> list[str]:
    argv = [sys.executable, "-m", "hil", "tcm", "--interface", str(cfg["interface"]),
            "--channel", str(cfg["channel"]), "--stats-out", stats_path, "--status-interval", "0"]
    if cfg.get("bitrate"):
        argv += ["--bitrate", str(cfg["bitrate"])]
    if cfg.get("allow_network"):
        argv.append("--allow-network")
    if lead_s is not None:
        argv += ["--lead-ms", str(lead_s * 1e3)]
    for s in tcm_sets:
        argv += ["--set", s]
    return argv


def _tcm_status(plant: PlantNode, now: float) -> tuple[bool, bool]:
    """(a TCM is commanding the actuators, its TCM_Status says it is not in limp-home)."""
    heard = not plant.commands_lost
    st = plant.receiver.value("TCM_Status", now)
    return heard, heard and st is not None and int(st.get("LimpHome", 0)) == 0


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
    from .rt_run import RealtimeRun   # it imports this module's pieces
    run = RealtimeRun(scenario, params, cal, cfg, tcm, tcm_sets, opts, stop, duration_s, wait_for_tcm)
    run.run()
    return run.result()


def tcm_silences(arrivals: dict[int, list[float]], cycle_by_id: dict[int, tuple[float, str, str]],
                 desched: list[dict[str, Any]], faults=()) -> list[dict[str, Any]]:
    """Where the TCM's periodic frames stopped on the bus for more than SILENCE_CYCLES cycles
    (``hil.rt_stats.merge_silences`` episodes over its messages), each with its ``cause``:
    ``injected fault`` (a fault of the scenario on one of those messages was active),
    ``rig descheduled`` / ``tcm descheduled`` (the machine held that node off the CPU then, for
    at least half the silence: the tick logs' episodes) or ``tcm`` (none of these: the TCM under
    test went quiet on its own)."""
    tcm_arrivals = {}
    for fid, ts in arrivals.items():
        cyc, name, sender = cycle_by_id[fid]
        if sender == "TCM" and cyc:
            tcm_arrivals[name] = (ts, cyc)
    eps = silence_episodes(tcm_arrivals)
    stalls = [(d["t_s"], d["desched_ms"], d["node"]) for d in desched]
    for ep in eps:
        lo, hi = ep["t_s"], ep["t_s"] + ep["gap_ms"] * 1e-3
        hit = [f for f in faults if (f.message is None or f.message in ep["messages"])
               and f.start_s < hi and f.end_s > lo]
        held = stalls_explaining(ep, stalls, TICK_S)
        if hit:
            ep["cause"] = "injected fault"
        elif held:
            ep["cause"] = "tcm descheduled" if all(who == "tcm" for who in held) else "rig descheduled"
        else:
            ep["cause"] = "tcm"
    return eps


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
def run_from_args(args, scenario: Scenario, params: ParamSet, cal: Calibration) -> RealtimeResult:
    """cmd_run's real-time branch: checks the options, runs, returns the result (with .realtime)."""
    from .cli import UsageError
    if not getattr(args, "realtime", False):
        raise UsageError("--interface, --channel, --bitrate, --tcm-command, --lead-ms and --allow-network need "
                         "--realtime (the lockstep run uses its own virtual bus)")
    try:
        lead_s = None if args.lead_ms is None else lead_s_from_ms(args.lead_ms)
    except ValueError as e:
        raise UsageError(str(e)) from None
    try:
        cfg = bus_settings(args.interface or ("virtual" if not os.environ.get("CAN_INTERFACE") else None),
                           args.channel, args.bitrate, allow_network=bool(args.allow_network))
    except BusError as e:
        raise UsageError(str(e)) from None
    if cfg["interface"] == "virtual" and args.tcm_command:
        raise UsageError("--tcm-command needs an interface that crosses processes (udp_multicast, socketcan)")
    tcm = args.tcm_command if args.tcm_command else "auto"
    tcm_sets = [s for s in (args.set or []) if s.strip().startswith("tcm.")]
    stop = threading.Event()
    from .record import StopSignals
    try:
        with StopSignals(stop):
            return run_realtime(scenario, params, cal, cfg, tcm=tcm, tcm_sets=tcm_sets,
                                opts=RtOptions.from_env(lead_s=lead_s), stop=stop)
    except (BusError, RealtimeError) as e:
        raise UsageError(str(e)) from None
