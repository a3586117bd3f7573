"""The TCM's phases (:class:`Phase`), what the controller owns and its components share -- the
phase state (:class:`TcmState`) and the actuator command (:class:`ActuatorCommand`) -- and what
it sends (:class:`TcmOutputs`). Each component's own state is in its module."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, auto

from dbc.enums import Gear, DriveMode, RefuseReason, ShiftPhase, ShiftType, TorqueRequestMode


class Phase(Enum):
    NEUTRAL = auto()      # P / N: both clutches open
    STANDSTILL = auto()   # D, a gear selected, clutch open, waiting for the pedal
    LAUNCH = auto()
    DRIVE = auto()        # one clutch locked and clamped
    PRESELECT = auto()    # synchronizer moving the target gear in on the free shaft
    RELEASE = auto()      # power-on upshift: off-going released until it slips
    TORQUE = auto()       # torque handover (or power-off crossover)
    INERTIA = auto()      # speed synchronisation
    FINISH = auto()       # on-coming locked, rising to clamp force


BUS_PHASE = {
    Phase.NEUTRAL: ShiftPhase.NONE, Phase.STANDSTILL: ShiftPhase.NONE, Phase.DRIVE: ShiftPhase.NONE,
    Phase.LAUNCH: ShiftPhase.LAUNCH, Phase.PRESELECT: ShiftPhase.PRESELECT, Phase.RELEASE: ShiftPhase.TORQUE,
    Phase.TORQUE: ShiftPhase.TORQUE, Phase.INERTIA: ShiftPhase.INERTIA, Phase.FINISH: ShiftPhase.FINISH,
}
SHIFTING = {Phase.PRESELECT, Phase.RELEASE, Phase.TORQUE, Phase.INERTIA, Phase.FINISH}


@dataclass
class TcmOutputs:
    force_c1_n: float = 0.0
    force_c2_n: float = 0.0
    sync_p1: int = 1
    sync_p2: int = 2
    sync_force_p1_n: float = 0.0       # shift-fork force per synchronizer (0: the actuator's full force)
    sync_force_p2_n: float = 0.0
    torque_request_mode: TorqueRequestMode = TorqueRequestMode.NONE
    torque_request_nm: float = 0.0
    current_gear: Gear = Gear.PARK
    target_gear: Gear = Gear.PARK
    shift_active: bool = False
    shift_phase: ShiftPhase = ShiftPhase.NONE
    shift_type: ShiftType = ShiftType.NONE
    drive_mode: DriveMode = DriveMode.P
    faults: dict[str, bool] = field(default_factory=dict)
    refused: RefuseReason = RefuseReason.NONE
    clutch_temp_est_c: tuple[float, float] = (20.0, 20.0)
    implausible: tuple[str, ...] = ()  # speed sensors the plausibility monitor has confirmed bad


@dataclass
class ActuatorCommand:
    """What the TCM commands, the one thing its components share: owned by the controller, built
    up anew each cycle in the pipeline's order and sent as it stands at the cycle's end. The clutch
    forces and synchronizer targets are written by the phase that runs (launch or shift control)
    and by the stall guard and limp-home's reactions; the engine torque request is cleared at the
    cycle's start, may be set by the phase, and protection's limits come last in a fixed order;
    the upshift's torque cut is set by an inertia phase or a coast engagement and ramped out by
    protection."""
    force_n: list[float] = field(default_factory=lambda: [0.0, 0.0])   # C1 and C2 [N]
    sync: list[int] = field(default_factory=lambda: [1, 2])            # P1 and P2: gear codes
    request: tuple[TorqueRequestMode, float] = (TorqueRequestMode.NONE, 0.0)
    cut: float = 0.0                   # torque cut in force [N m] (ramped in and out)


@dataclass
class TcmState:
    """The phase state, owned by the controller: where the TCM is in its phases. Launch and shift
    control write it in their phase transitions (tcm.phase.enter_phase); the rest of the TCM reads
    it."""
    phase: Phase = Phase.NEUTRAL
    gear: int = 0                      # gear whose clutch carries the torque (0: none)
    target: int = 0
    kind: ShiftType = ShiftType.NONE
    controlling: int = 0               # gear whose clutch controls the inertia phase
    reverse: bool = False
    t_phase_s: float = 0.0             # time spent in the current phase
    t_shift_s: float = 0.0             # time since the shift was decided
    t_since_shift_s: float = 1e9
    integ: float = 0.0                 # the running phase's PI integral
    lock_timer_s: float = 0.0          # the running phase's lock (or unlock) confirmation timer
    aborted_shifts: int = 0
    # scoped to a phase: its entry ends them
    creeping: bool = False             # STANDSTILL: the creep force is on
    coast_engage: bool = False         # LAUNCH is a coast engagement: pedal off, the engine pulled up to its shaft
    limp_hold_s: float = 0.0           # DRIVE: limp-home took a shift's target mid-way: its open-loop inertia phase, at most
