"""Lockstep runner: plant and TCM on an in-process python-can bus under a simulated clock.

Every 10 ms tick: the plant reads what reached its bus, integrates to now and sends its frames;
the TCM reads what reached its bus and sends its commands. Every frame is really encoded, sent
through a python-can bus (:class:`hil.rig.lockstep_bus.LockstepBus`: python-can's ``virtual`` without
its per-receiver deep copies), received and decoded. A third bus instance taps the bus for the
CAN log and the trace, as a bus monitor would. Timestamps are the simulated time of the sender
(``preserve_timestamps``), so the same scenario gives byte-identical trace and log.
"""
from __future__ import annotations

import gc
import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from dbc import Receiver, load_database
from plant import kernel as K
from plant.node import PlantNode
from plant.params import ParamSet, load_params
from plant.physics import RPM_PER_RAD_S
from tcm.calibration import Calibration, load_calibration
from tcm.node import TcmNode

from hil.rig.faults import FaultEvent
from hil.rig.injector import FaultInjector
from hil.rig.lockstep_bus import LockstepBus
from hil.rig.scenario import Scenario, load_scenario

TICK_S = 0.01
_channel_ids = itertools.count()

TRACE_COLUMNS = (
    "t_s", "app_pct", "brake_pct", "grade_rad", "lever", "gear", "target_gear", "shift_phase",
    "engine_rpm", "input1_rpm", "input2_rpm", "co1_rpm", "co2_rpm", "v_kmh", "accel_m_s2",
    "force_c1_n", "force_c2_n", "force_c1_set_n", "force_c2_set_n", "torque_c1_nm", "torque_c2_nm",
    "torque_c1_min_nm", "torque_c2_min_nm", "engine_torque_nm", "locked_c1", "locked_c2",
    "sync_p1", "sync_p2", "clutch_temp_c1_c", "clutch_temp_c2_c", "friction_energy_c1_j",
    "friction_energy_c2_j", "distance_m", "drive_mode", "limp_home", "fault_engine", "fault_vehicle",
    "fault_shafts", "fault_feedback", "refuse_reason", "clutch_temp_est_c1_c", "clutch_temp_est_c2_c",
    "commands_lost", "clutch_temp_warning", "clutch_temp_critical", "fault_lever",
)
#: position of each column in a trace row
COLUMN_INDEX = {c: i for i, c in enumerate(TRACE_COLUMNS)}
STATUS_COLUMNS = (("drive_mode", "DriveMode"), ("limp_home", "LimpHome"), ("fault_engine", "FaultEngineData"),
                  ("fault_vehicle", "FaultVehicleSpeed"), ("fault_shafts", "FaultShaftSpeeds"),
                  ("fault_feedback", "FaultActuatorFeedback"), ("refuse_reason", "RefuseReason"),
                  ("clutch_temp_est_c1_c", "ClutchTempEstC1"), ("clutch_temp_est_c2_c", "ClutchTempEstC2"))
STATUS_TAIL = (("clutch_temp_warning", "FaultClutchTempWarning"), ("clutch_temp_critical", "FaultClutchTempCritical"),
               ("fault_lever", "FaultLever"))


#: receiver error kinds that are not faults of the contract's own frames: an id the DBC does not
#: have is foreign traffic (an unknown_id_flood, another bus's gateway), which a node's acceptance
#: filter would drop; it is reported apart so a flood does not look like a broken run
FOREIGN_KINDS = ("unknown_id",)


def frame_error_counts(*receivers) -> dict[str, int]:
    """Rejected frames by error kind (dbc.ERROR_KINDS), summed over the receivers."""
    out: dict[str, int] = {}
    for rx in receivers:
        for kind, n in rx.errors.items():
            out[kind] = out.get(kind, 0) + n
    return out


@dataclass
class RunResult:
    scenario: Scenario
    trace: dict[str, np.ndarray]
    plant: PlantNode
    tcm: Any
    frames_sent: int
    frames_received: int
    #: frames of the contract's messages the receivers rejected (CRC, counter, DLC, range, ...);
    #: frames with unknown ids are not in it (``frame_errors_by_kind["unknown_id"]``)
    frame_errors: int
    wall_s: float
    log: list[can.Message] = field(default_factory=list)
    fault_events: list[FaultEvent] = field(default_factory=list)
    #: every receiver error kind, unknown ids included, summed over the plant's and the TCM's
    #: receivers (empty when the TCM's receiver is not in this process)
    frame_errors_by_kind: dict[str, int] = field(default_factory=dict)


def adaptation_of(controller) -> dict[str, Any]:
    """Our TCM controller's friction adaptation, per clutch: ``ratio`` (learned k-factor over the
    calibrated one) and ``learned_s`` (the slip it learned from)."""
    s = controller.adaptation.s
    return {f"c{h + 1}": {"ratio": round(s.friction_ratio[h], 4), "learned_s": round(s.adapted_s[h], 2)}
            for h in (0, 1)}


def tcm_adaptation(result) -> dict[str, Any] | None:
    """What our TCM's friction adaptation learned in the drive (:func:`adaptation_of`): from the
    TCM in this process, or as our TCM in a child process reported it at its end (real or virtual time);
    None for an external TCM, whose state is its own."""
    controller = getattr(result.tcm, "controller", None)
    if controller is not None:
        return adaptation_of(controller)
    return ((getattr(result, "realtime", None) or getattr(result, "virtual_time", None) or {})
            .get("tcm_adaptation"))


def initial_status(scenario: Scenario) -> dict[str, Any]:
    """TCM_Status signals the trace shows before the first status frame is heard."""
    return {"CurrentGear": 8, "TargetGear": 8, "ShiftPhase": 0, "DriveMode": 0, "LimpHome": 0,
            "FaultEngineData": 0, "FaultVehicleSpeed": 0, "FaultShaftSpeeds": 0, "FaultActuatorFeedback": 0,
            "RefuseReason": 0, "FaultClutchTempWarning": 0, "FaultClutchTempCritical": 0, "FaultLever": 0,
            "ClutchTempEstC1": scenario.ambient_c, "ClutchTempEstC2": scenario.ambient_c}


def trace_row(now: float, plant: PlantNode, status: dict[str, Any], first: bool = False) -> tuple:
    """One row of TRACE_COLUMNS: time ``now``, the plant's state, the last TCM_Status heard."""
    pt = plant.powertrain
    d = plant.driver_now
    x, out = pt.x.tolist(), pt.out.tolist()     # Python floats in one call each, not one per column
    return (now, 100 * d.app, 100 * d.brake, d.grade_rad, int(d.lever), int(status["CurrentGear"]),
            int(status["TargetGear"]), int(status["ShiftPhase"]),
            x[K.X_WE] * RPM_PER_RAD_S, abs(x[K.X_WP1]) * RPM_PER_RAD_S, abs(x[K.X_WP2]) * RPM_PER_RAD_S,
            x[K.X_WCO1] * RPM_PER_RAD_S, x[K.X_WCO2] * RPM_PER_RAD_S, pt.v_vehicle_m_s * 3.6,
            plant._accel_m_s2, x[K.X_F1], x[K.X_F2], plant.inputs.force_c1_set_n,
            plant.inputs.force_c2_set_n, out[K.O_TC1_MEAN], out[K.O_TC2_MEAN],
            0.0 if first else out[K.O_TC1_MIN], 0.0 if first else out[K.O_TC2_MIN], out[K.O_TE_MEAN],
            int(x[K.X_LOCK1] > 0), int(x[K.X_LOCK2] > 0), pt.sync_engaged(1), pt.sync_engaged(2),
            x[K.X_TEMP1], x[K.X_TEMP2], x[K.X_E_FRIC1], x[K.X_E_FRIC2], x[K.X_POS],
            *(status[sig] for _, sig in STATUS_COLUMNS), int(plant.commands_lost),
            *(status[sig] for _, sig in STATUS_TAIL))


def drain(bus: can.BusABC) -> list[can.Message]:
    """Everything waiting on a bus now, without blocking."""
    if isinstance(bus, LockstepBus):
        return bus.drain()
    out = []
    while True:
        m = bus.recv(timeout=0.0)
        if m is None:
            return out
        out.append(m)


def _lockstep_buses(channel: str, interface: str) -> list[can.BusABC]:
    if interface == "lockstep":
        return [LockstepBus(channel) for _ in range(3)]
    if interface == "virtual":        # python-can's own (copies every frame per receiver): the cross-check
        return [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True, receive_own_messages=False)
                for _ in range(3)]
    raise ValueError(f"lockstep runs on the 'lockstep' or the 'virtual' bus, not {interface!r}")


class LockstepSession:
    """The lockstep loop one 10 ms tick at a time. :func:`run_lockstep` drives it to the end;
    ``hil.testing.drives``'s live drives step it and change the driver between ticks (``driver``: any
    callable t -> DriverInputs, the scenario by default). :meth:`close` it when done (it gives
    the garbage collector back the heap it froze); :func:`run_lockstep` and live drives do."""

    def __init__(self, scenario: Scenario | str | Path, params: ParamSet | None = None, cal: Calibration | None = None,
                 bus: str = "lockstep", driver=None) -> None:
        if isinstance(scenario, (str, Path)):
            scenario = load_scenario(str(scenario))       # a built-in's name or a scenario file
        elif not isinstance(scenario, Scenario):
            raise TypeError(f"scenario: a Scenario, a built-in's name or a file's path, not {type(scenario).__name__}")
        self.scenario = scenario
        self.params = params or load_params()
        cal = cal or load_calibration()
        db = load_database()
        self._monitor = Receiver(db, messages=("TCM_Status",))   # the rig reads the TCM as any receiver would
        self._status_id = db.get_message_by_name("TCM_Status").frame_id
        self.plant = PlantNode(self.params, driver or scenario, ambient_c=scenario.ambient_c)
        self.tcm = TcmNode(cal)
        channel = f"dct-hil-lockstep-{next(_channel_ids)}"
        self._buses = _lockstep_buses(channel, bus)
        #: one tuple of TRACE_COLUMNS per tick run (columns are made once, in :meth:`result`)
        self.rows: list[tuple] = []
        self.log: list[can.Message] = []
        #: the last frame heard of every identifier (a live drive's view of the bus)
        self.last_frames: dict[int, can.Message] = {}
        self.sent = 0
        self.status = self._no_status = initial_status(scenario)
        self.injector = FaultInjector(scenario.faults)
        self.n_ticks = int(round(scenario.duration_s / TICK_S))
        self.k = 0
        self.finished = False
        self.wall_s = 0.0
        # The heap that exists now (numba, cantools, scipy, a sweep's earlier results: ~170k
        # objects) leaves the collector's view while the drive runs: a run keeps ~40k objects
        # alive (its CAN log, the trace), which set off a full collection every two or three runs,
        # 70-90 ms each over the whole heap. Frozen, a full collection scans only the drive's own
        # objects. Given back in close(); only if nobody else froze the heap.
        self._froze_heap = gc.get_freeze_count() == 0
        if self._froze_heap:
            gc.freeze()

    @property
    def t_s(self) -> float:
        """Time of the last tick run (-TICK_S before the first)."""
        return (self.k - 1) * TICK_S

    def step(self) -> bool:
        """Run the next tick; False (and nothing run) once the drive is over."""
        if self.finished:
            return False
        t0 = time.perf_counter()
        k = self.k
        now = k * TICK_S
        plant_bus, tcm_bus, tap = self._buses
        plant, tcm, injector = self.plant, self.tcm, self.injector
        for m in injector.apply(plant.step(now, drain(plant_bus)), now):
            plant_bus.send(m)
            self.sent += 1
        for m in injector.apply(tcm.step(now, drain(tcm_bus)), now):
            tcm_bus.send(m)
            self.sent += 1
        monitor, log, last, status_id = self._monitor, self.log, self.last_frames, self._status_id
        for m in drain(tap):
            if m.channel is not None:
                m.channel = None      # the virtual bus's channel name is ours, not the log's
            log.append(m)
            last[m.arbitration_id] = m
            if m.arbitration_id == status_id:     # its acceptance filter: the rest is not its business
                monitor.feed(m, now)
        # what the bus says now: only frames with a good CRC and counter count; while TCM_Status
        # is not heard (timed out, E2E-invalid: a dead TCM) the TCM's columns show the values
        # before the first frame -- gear 8, unknown -- and not the last status forever
        st = monitor.value("TCM_Status", now)
        self.status = st if st is not None else self._no_status
        self.rows.append(trace_row(now, plant, self.status, first=not k))
        self.k = k + 1
        stopped_after = self.scenario.end_when_stopped_after_s
        if self.k > self.n_ticks or (stopped_after is not None and now > stopped_after
                                     and abs(plant.powertrain.v_vehicle_m_s) < 0.05):
            self.finished = True
        self.wall_s += time.perf_counter() - t0
        return True

    def close(self) -> None:
        for b in self._buses:
            b.shutdown()
        if self._froze_heap:
            self._froze_heap = False
            gc.unfreeze()

    def result(self) -> RunResult:
        columns = zip(*self.rows) if self.rows else ((),) * len(TRACE_COLUMNS)
        trace = {c: np.asarray(v) for c, v in zip(TRACE_COLUMNS, columns)}
        plant, tcm = self.plant, self.tcm
        by_kind = frame_error_counts(plant.receiver, tcm.receiver)
        errors = sum(n for k, n in by_kind.items() if k not in FOREIGN_KINDS)
        return RunResult(self.scenario, trace, plant, tcm, self.sent, plant.frames_received + tcm.frames_received,
                         errors, self.wall_s, self.log, self.injector.events, by_kind)


def run_lockstep(scenario: Scenario | str | Path, params: ParamSet | None = None, cal: Calibration | None = None,
                 bus: str = "lockstep") -> RunResult:
    session = LockstepSession(scenario, params, cal, bus)
    try:
        while session.step():
            pass
    finally:
        session.close()
    return session.result()


def write_trace_csv(trace: dict[str, np.ndarray], path: Path) -> None:
    ints = {"lever", "gear", "target_gear", "shift_phase", "locked_c1", "locked_c2", "sync_p1", "sync_p2",
            "drive_mode", "limp_home", "fault_engine", "fault_vehicle", "fault_shafts", "fault_feedback",
            "refuse_reason", "commands_lost", "clutch_temp_warning", "clutch_temp_critical",
            "fault_lever"}
    cols = list(trace)
    n = len(trace[cols[0]])
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(",".join(cols) + "\n")
        for i in range(n):
            f.write(",".join(str(int(trace[c][i])) if c in ints else
                             f"{trace[c][i]:.3f}" if c == "t_s" else f"{trace[c][i]:.6g}" for c in cols) + "\n")


def write_can_log(messages: list[can.Message], path: Path, channel: str = "vcan0") -> None:
    """candump -L format, written by python-can's own writer."""
    with can.CanutilsLogWriter(str(path), channel=channel) as w:
        for m in messages:
            w.on_message_received(m)
