"""What the TCM holds between cycles (:class:`TcmState`), what it sends (:class:`TcmOutputs`),
and its phases (:class:`Phase`), shared by the controller and its phase modules."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, auto
from typing import TYPE_CHECKING

from dbc.enums import Gear, DriveMode, RefuseReason, ShiftPhase, ShiftType, TorqueRequestMode


if TYPE_CHECKING:
    from .adaptation import AdaptationState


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
    phase: Phase = Phase.NEUTRAL
    gear: int = 0                      # gear whose clutch carries the torque (0: none)
    target: int = 0
    kind: ShiftType = ShiftType.NONE
    t_phase_s: float = 0.0             # time spent in the current phase
    t_shift_s: float = 0.0             # time since the shift was decided
    t_since_shift_s: float = 1e9
    shift_wanted: bool = False         # in DRIVE: the schedule wants another gear (the shift waits)
    integ: float = 0.0
    ramp: float = 0.0
    w_ref: float = 0.0
    slip_ref: float = 0.0
    slip_rate: float = 0.0
    inertia_slip_sign: float = 1.0     # the on-coming slip's sign as the inertia phase began
    launch_accel: float = 0.0          # engine acceleration reference of the launch [rad/s^2]
    launch_shaft_accel: float = 0.0    # the launch clutch's shaft acceleration, low-passed [rad/s^2]
    closing: bool = False              # the launch's final approach has begun (eq. 4.2)
    close_t_s: float = 0.0             # ... this long ago,
    close_slip0: float = 0.0           # at this slip [rad/s]
    close_rate0: float = 0.0           # falling at this rate [rad/s^2]
    close_duration_s: float = 0.0      # and is to bring it to launch.close_near_rpm in this time
    launch_app: float = 0.0            # the pedal (0..1) the launch saw the cycle before
    tip_out: bool = False              # the pedal fell in this launch and the reference is above its target
    tip_in: bool = False               # the pedal rose with the reference at its target, the PI not caught up yet
    launch_factor: float = 1.0         # launch target speed factor now (thermal warning: towards its factor)
    rollback_nm: float = 0.0           # the launch's roll-back correction, integral part [N m]
    launch_behind_m: float = 0.0       # how far the car is behind where the launch began (>= 0) [m]
    launch_on_shaft: bool = False      # a re-engagement: the clutch's shaft turned above launch.close_min_shaft_rpm
    launch_descent: float = 0.0        # ... with the engine above its shaft: the reference's descent rate then [rad/s^2]
    launch_descent_s: float = 0.0      # ... which it has been ramping in to for this long [s]
    coast_engage: bool = False         # LAUNCH is a coast engagement: pedal off, the engine pulled up to its shaft
    lock_timer_s: float = 0.0
    force_entry_n: float = 0.0
    limp_hold_s: float = 0.0           # limp-home took a shift's target mid-way: its open-loop inertia phase, at most
    limp_hold_nm: float = 0.0          # ... with the inertia phase's PI integral kept [N m]
    limp_shaft_accel: float = 0.0      # ... and its on-coming shaft's acceleration, low-passed [rad/s^2]
    controlling: int = 0               # gear whose clutch controls the inertia phase
    kickdown_deepened: bool = False    # the shift's target was taken deeper in its flare (_deepen_kickdown)
    aborted_shifts: int = 0
    reverse: bool = False
    creeping: bool = False
    #: the adaptation's state (tcm.adaptation), for the read-only views below only
    adaptation: AdaptationState | None = field(default=None, repr=False, compare=False)

    @property
    def friction_ratio(self) -> list[float]:
        """Read-only view for hil.runner.adaptation_of: the adaptation's learned ratios."""
        return self.adaptation.friction_ratio

    @property
    def adapted_s(self) -> list[float]:
        """Read-only view for hil.runner.adaptation_of: the time each clutch learned from."""
        return self.adaptation.adapted_s

