"""Protection: the clutches' heat, limp-home, the actuator watch, and the engine torque limits.

:class:`Protection` owns :class:`ProtectionState`. Once per cycle, on the validated inputs and
before the phase runs: ``watch_actuators`` (is each clutch following its command?), ``thermal``
(the clutches' temperature estimate and the over-temperature flag) and ``update_limp`` (whether
slip control is possible; limp-home and its recovery). After the phase: ``limit_torque``, which
may lower the engine torque request the phase left in the :class:`~tcm.state.ActuatorCommand`
(the upshift's torque cut ramping out, limp-home's and neutral's engine-speed limits, the limit
while a clutch does not follow). What limp-home does to a launch or a shift under way is the
launch and shift control's (the controller calls them when ``update_limp`` says limp begins).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from dbc.enums import TorqueRequestMode

from . import laws, thermal
from .calibration import Calibration
from .inputs import TcmInputs
from .plausibility import PlausibilityState
from .schedule import shaft_of
from .state import ActuatorCommand, Phase

_SHAFT_SENSORS = frozenset({"input1", "input2", "output"})


@dataclass
class ProtectionState:
    temp_c: list[float] = field(default_factory=lambda: [math.nan, math.nan])   # per clutch, estimated
    overheated: bool = False
    limp: bool = False
    degraded: bool = False             # a cause of limp-home is present now (limp stays for recover_s after)
    engine_valid_s: float = 0.0        # time slip control has been possible without a break
    powered_s: float = 0.0             # time since power-up (the first cycle)
    heard: bool = False                # slip control has been possible at least once since power-up
    limp_limit_nm: float | None = None  # limp-home engine speed limit as a torque limit, while active
    actuator_limit_nm: float | None = None  # the torque limit while a clutch does not follow, and as it goes out
    actuator_lag_s: list[float] = field(default_factory=lambda: [0.0, 0.0])   # per clutch: not following
    actuator_expect_n: list[float] = field(default_factory=lambda: [0.0, 0.0])  # what a healthy one reaches


class Protection:
    """Heat, limp-home, actuator watch, torque limits."""

    def __init__(self, cal: Calibration):
        self.cal = cal
        self.s = ProtectionState()

    # ---- before the phase ------------------------------------------------------------------
    def watch_actuators(self, inp: TcmInputs, force_cmd: list[float], dt: float) -> None:
        """Time each clutch's actual force (feedback) has stayed well below what the TCM commanded
        (``force_cmd``, as the cycle before left it: its commands lost on the way, the actuator
        without power). Once it counts as not following, it does until the feedback meets the
        command again: a small command that the open clutch happens to be near must not end it."""
        s, c = self.s, self.cal.clutch
        for h in (0, 1):
            actual = inp.force(h + 1)
            # a healthy actuator rises at its rate: a command step is judged against where it
            # could be by now, not against the step (else a healthy clutch would count as lost),
            # and as of a cycle ago (the feedback comes a cycle or two after the command)
            cmd = s.actuator_expect_n[h]
            want = force_cmd[h]
            s.actuator_expect_n[h] = want if want <= cmd else min(want, cmd + c.actuator_rise_rate_n_s * dt)
            if not inp.feedback_valid:
                s.actuator_lag_s[h] = 0.0
            elif self.not_following_h(h):
                meets = abs(actual - cmd) <= c.actuator_back_margin_n + c.actuator_back_fraction * cmd
                s.actuator_lag_s[h] = 0.0 if meets else s.actuator_lag_s[h] + dt
            else:
                lagging = actual < c.actuator_lag_fraction * cmd - c.actuator_lag_margin_n
                s.actuator_lag_s[h] = s.actuator_lag_s[h] + dt if lagging else 0.0

    def not_following(self, gear: int) -> bool:
        """``gear``'s clutch does not follow its command."""
        return self.not_following_h(shaft_of(gear) - 1)

    def not_following_h(self, h: int) -> bool:
        return self.s.actuator_lag_s[h] >= self.cal.clutch.actuator_lost_s - 1e-9

    def thermal(self, inp: TcmInputs, force_cmd: list[float], friction_ratio: list[float],
                plaus: PlausibilityState, dt: float) -> None:
        """Each clutch's temperature from the friction power the TCM believes it dissipates (its
        actual force, or the command without feedback; the learned ``friction_ratio``; the slip if
        ``plaus`` knows it), and the over-temperature flag with its hysteresis."""
        s, cal = self.s, self.cal
        ratio = friction_ratio
        for h in (0, 1):
            if math.isnan(s.temp_c[h]):
                s.temp_c[h] = inp.ambient_c + cal.thermal.housing_offset_k
            force = inp.force(h + 1)
            if not inp.feedback_valid:
                force = force_cmd[h]
            # without engine or shaft speeds the slip is unknown: only the cooling is modelled then
            known = plaus.engine_known and (inp.shafts_valid or plaus.output_known)
            slip = inp.omega_engine_rad_s - inp.omega_in(h + 1) if known else 0.0
            s.temp_c[h] = thermal.temperature_step_c(s.temp_c[h], force, slip, inp.ambient_c, dt, cal,
                                                     ratio[h])
        hottest = max(s.temp_c)
        if hottest > cal.thermal.critical_c:
            s.overheated = True
        elif hottest < cal.thermal.recover_c:
            s.overheated = False

    def warm(self) -> bool:
        """The hotter clutch is above thermal.warning_c."""
        return max(self.s.temp_c) > self.cal.thermal.warning_c

    def update_limp(self, inp: TcmInputs, engine_speed_ok: bool, plaus: PlausibilityState,
                    dt: float) -> tuple[bool, bool]:
        """Slip control is possible when the engine speed is measured and plausible
        (``engine_speed_ok``), the shaft frame is there and at most one shaft sensor has failed (an
        implausible engine speed has a substitute only while a clutch is locked; one bad shaft
        sensor has one, two have not). Without it, limp-home: it holds a safe gear, no slip control,
        and ends once slip control has been possible for limp.recover_s. At power-up, before the
        plant was ever heard, it waits limp.power_up_grace_s (the receivers' timeout) first. Returns (whether
        ``degraded`` changed this cycle, whether limp-home begins this cycle)."""
        s, cal = self.s, self.cal
        bad = plaus.failed_set()
        ok = engine_speed_ok and inp.shafts_valid and len(bad & _SHAFT_SENSORS) < 2
        s.engine_valid_s = s.engine_valid_s + dt if ok else 0.0
        s.powered_s += dt
        s.heard = s.heard or ok
        changed = s.degraded == ok
        s.degraded = not ok
        if not ok and not s.heard and s.powered_s <= cal.limp.power_up_grace_s + 1e-9:
            return changed, False      # power-up, nothing heard yet and no timeout passed: waiting, not lost
        begins = False
        if not ok:
            begins = not s.limp
            s.limp = True
        elif s.limp and s.engine_valid_s >= cal.limp.recover_s:
            s.limp = False
        return changed, begins

    # ---- after the phase -------------------------------------------------------------------
    def limit_torque(self, inp: TcmInputs, phase: Phase, gear: int, cmd: ActuatorCommand,
                     plaus: PlausibilityState, dt: float) -> None:
        """The engine torque limits, in this order, on the request the phase left in ``cmd``:
        the upshift's cut ramping out, limp-home's speed limit, neutral's, the actuator watch's
        (for ``gear``, the gear that carries the drive)."""
        self.torque_cut(inp, phase, cmd, dt)
        self.limp_speed_limit(inp, phase, cmd, plaus, dt)
        self.neutral_speed_limit(inp, phase, cmd, plaus)
        self.actuator_torque_limit(inp, phase, gear, cmd, plaus, dt)

    def torque_cut(self, inp: TcmInputs, phase: Phase, cmd: ActuatorCommand, dt: float) -> None:
        """Apply the power-on upshift torque cut [N m]; outside the inertia phase ramp it out."""
        cal = self.cal
        if cmd.cut <= 0.0:
            return
        demand = max(inp.torque_demand_nm, 0.0)
        if phase is not Phase.INERTIA:
            cmd.cut = max(0.0, cmd.cut - cal.intervention.upshift_cut_fraction * demand * dt / cal.intervention.cut_release_s)
        if cmd.request[0] is TorqueRequestMode.NONE and cmd.cut > 0.0:
            cmd.request = (TorqueRequestMode.LIMIT, demand - cmd.cut)

    def limp_speed_limit(self, inp: TcmInputs, phase: Phase, cmd: ActuatorCommand, plaus: PlausibilityState,
                         dt: float) -> None:
        """Limp-home holds one gear: keep the engine below limp.engine_speed_max_rpm by a torque
        limit request, on the engine speed the TCM trusts (the locked input shaft if need be).
        DRIVE with the actuator feedback lost holds its gear too (no shift decisions): there the
        limit is limp.hold_engine_speed_max_rpm, below the fuel cut. The limit moves at
        limp.speed_limit_ramp_nm_s from the torque the engine gives, in and out: a step would set
        the driveline shuffling."""
        s, cal = self.s, self.cal
        demand = max(inp.torque_demand_nm, 0.0)
        if not plaus.engine_known or cmd.request[0] is not TorqueRequestMode.NONE:
            s.limp_limit_nm = None
            return
        held = not inp.feedback_valid and phase is Phase.DRIVE
        rate = cal.limp.speed_limit_ramp_nm_s
        if s.limp or held:
            max_rpm = None if s.limp else cal.limp.hold_engine_speed_max_rpm
            target = laws.speed_limit_torque_nm(inp.omega_engine_rad_s, cal, max_rpm)
            if s.limp_limit_nm is None:
                if target >= demand:
                    return
                s.limp_limit_nm = max(min(inp.torque_engine_nm, demand), 0.0)
        elif s.limp_limit_nm is None:
            return
        else:
            target = demand                            # the gear is free again: ramp out
        s.limp_limit_nm = laws.rate_limit(s.limp_limit_nm, target, rate, rate, dt)
        if s.limp_limit_nm >= demand:
            s.limp_limit_nm = None                     # the driver asks for less: no limit
            return
        cmd.request = (TorqueRequestMode.LIMIT, s.limp_limit_nm)

    def neutral_speed_limit(self, inp: TcmInputs, phase: Phase, cmd: ActuatorCommand,
                            plaus: PlausibilityState) -> None:
        """P or N (both clutches open): keep a free-revving engine below
        driver.neutral_engine_speed_max_rpm by a torque limit request. No ramp: nothing is coupled
        to the wheels."""
        cal = self.cal
        if phase is not Phase.NEUTRAL or not plaus.engine_known or cmd.request[0] is not TorqueRequestMode.NONE:
            return
        # below zero above the limit: a free engine held at zero net torque keeps its speed, one
        # asked for less than its friction is cut and comes down
        target = laws.speed_limit_torque_nm(inp.omega_engine_rad_s, cal, cal.driver.neutral_engine_speed_max_rpm,
                                            cal.driver.neutral_limit_min_nm)
        if target < max(inp.torque_demand_nm, 0.0):
            cmd.request = (TorqueRequestMode.LIMIT, target)

    def actuator_torque_limit(self, inp: TcmInputs, phase: Phase, gear: int, cmd: ActuatorCommand,
                              plaus: PlausibilityState, dt: float) -> None:
        """While the clutch of the gear that should carry the drive does not follow, or while the
        car waits in a gear with its engine speed unknown (engine frame lost: no launch can be
        controlled), ask the engine for no more than clutch.actuator_lost_torque_nm: it would
        flare to the fuel cut against an open clutch, and the clutch would have that much more
        to pull down once it can act again. (The TCM's requests still reach the ECM when only
        the ECM's frames to the TCM are lost.)"""
        s = self.s
        if cmd.request[0] is TorqueRequestMode.RAISE or not 1 <= gear <= 7:
            return                       # a shift's blip is its own (a power-on downshift's flare goes on)
        c = self.cal.clutch
        driving = phase in (Phase.LAUNCH, Phase.DRIVE, Phase.FINISH) and self.not_following(gear)
        waiting_blind = phase is Phase.STANDSTILL and not plaus.engine_known
        if driving or waiting_blind:
            s.actuator_limit_nm = c.actuator_lost_torque_nm
        elif s.actuator_limit_nm is not None:
            # the clutch follows again: the limit goes out at clutch.actuator_back_ramp_nm_s (a
            # step would give the re-engaging clutch the driver's whole torque at once)
            s.actuator_limit_nm += c.actuator_back_ramp_nm_s * dt
            if s.actuator_limit_nm >= max(inp.torque_demand_nm, 0.0):
                s.actuator_limit_nm = None
                return
        else:
            return
        # with another limit asked for (a given-up upshift's torque cut ramping out) the lower one
        # holds, so the engine cannot flare against the open clutches
        if cmd.request[0] is TorqueRequestMode.NONE or s.actuator_limit_nm < cmd.request[1]:
            cmd.request = (TorqueRequestMode.LIMIT, s.actuator_limit_nm)
