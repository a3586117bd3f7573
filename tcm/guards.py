"""Shift control's guards: what limp-home does to a shift under way, a shift whose clutch stops
following its command, and limp-home's open-loop inertia phase. A part of shift control
(:class:`tcm.shifting.ShiftControl` derives from :class:`ShiftGuards`), in its own module to be
read on its own.
"""
from __future__ import annotations

from dbc.enums import ShiftType

from . import laws
from .inputs import TcmInputs
from .launch import LaunchControl
from .phase import PhaseControl
from .schedule import shaft_of
from .state import SHIFTING, Phase


class ShiftGuards(PhaseControl):
    """Limp-home and the actuator watch acting on a shift (shift control's)."""

    launch: LaunchControl              # set by ShiftControl: a lost shift is re-engaged as a launch

    def limp_begins(self, inp: TcmInputs) -> None:
        """Limp-home begins in a shift (no slip control from now on). A shift whose on-coming
        carries the drive already, or whose gear left would over-rev, is held in its target; any
        other goes back to the gear it left."""
        p = self.p
        if p.target != p.gear and inp.sync(shaft_of(p.target)) == p.target and (
                (p.phase in (Phase.INERTIA, Phase.FINISH) and self._carrying_gear() == p.target)
                or self.signals.overrevs(p.gear)
                or (inp.engine_valid and inp.shafts_valid and self._limp_overrevs_upshift())):
            # the on-coming carries the drive already, or the gear the shift leaves would
            # over-rev: limp holds the target (sent back to the off-going, the off-going's clutch
            # would clamp onto a shaft far faster than the engine, or hold it in the fuel cut)
            self._limp_inertia_hold(inp)
            self._hold_target()
        else:
            self._abort()

    def actuator_lost(self, inp: TcmInputs) -> bool:
        """The clutch a shift under way hangs on does not follow (its commands lost, the actuator
        without power): the shift cannot be controlled. Before the off-going lets go (PRESELECT)
        the shift is given up and DRIVE re-engages the gear once its clutch slips; from RELEASE on
        (the next gear preselected) the target gear is re-engaged under engine-speed control, as
        after a stall guard's hand-over -- except in a power-on downshift's flare, which goes on.
        A shift going on blind would wind the on-coming's slip controller up to its force limit
        while the free engine runs into its fuel cut, and take the engine down at once when the
        commands come back."""
        p = self.p
        if p.phase not in SHIFTING or p.target == p.gear:
            return False
        # an off-going clutch let go early only flares the engine, which the shift's slip control
        # takes care of
        synced = inp.sync(shaft_of(p.target)) == p.target
        if p.phase is Phase.INERTIA and p.controlling == p.gear and synced:
            # a power-on downshift's flare: the off-going letting go only flares the engine
            # sooner towards the on-coming's speed, which the shift waits for anyway (handed over
            # here, the launch's final approach would meet an engine flaring through the shaft
            # speed and clamp the on-coming hard)
            return False
        carrying = self._carrying_gear()
        if not self.protection.not_following(carrying):
            return False
        if p.phase is Phase.PRESELECT:
            self._abort()
            return True
        p.aborted_shifts += 1
        p.t_since_shift_s = 0.0
        g = p.target
        if not synced:
            # a deepened kickdown whose synchronizer never got its gear in (its commands lost with
            # the clutches'): the gear that is in on that shaft, if one fits the speed, else the
            # off-going's
            engaged = inp.sync(shaft_of(g))
            g = engaged if 1 <= engaged <= 6 and shaft_of(engaged) == shaft_of(g) and not self.signals.overrevs(engaged) \
                else p.gear
        self.launch.reengage(inp, g)
        return True

    def _carrying_gear(self) -> int:
        """The gear whose clutch the drive hangs on in a shift: the off-going until it slips, the
        clutch bringing the engine to its new speed in an inertia phase, else the on-coming."""
        p = self.p
        if p.phase in (Phase.PRESELECT, Phase.RELEASE):
            return p.gear
        if p.phase is Phase.INERTIA:
            return p.controlling
        return p.target

    def _limp_overrevs_upshift(self) -> bool:
        """An upshift whose gear left already turns its shaft above limp.engine_speed_max_rpm:
        held there (limp-home makes no shifts), the engine would run at its fuel cut and the limp's
        own speed limit would take the car down to it. Only for an engine speed in doubt with its
        frame and the shafts' in order (the open-loop inertia phase needs the engine's torque and
        the shafts' speeds): with the engine frame or the shaft frame lost, going back to the gear
        left is the gentler way."""
        p = self.p
        return p.target > p.gear and self.signals.guard_shaft_speed(p.gear) > self.cal.limp.engine_speed_max_rpm * laws.RAD_S_PER_RPM

    def _limp_inertia_hold(self, inp: TcmInputs) -> None:
        """Limp-home takes a shift's target before the on-coming has brought the engine to its
        shaft: the rest of the inertia phase runs open loop (the engine speed is no longer
        trusted, _limp_inertia_step), along the slip reference the phase had, or, from a torque
        phase whose gear left over-revs, along a new one: the engine still turns with the
        off-going's shaft there, so the slip is the two shafts' difference, taken out over
        limp.inertia_time_factor times the inertia phase's time for the pedal. (Ramped at once to
        the limp clamp, or held at a constant force, the on-coming would yank the engine down and
        lock at full deceleration.)"""
        s, p, cal = self.s, self.p, self.cal
        if not (inp.engine_valid and inp.shafts_valid):
            return               # the open loop needs the engine's torque and the shafts' speeds
        if p.phase in (Phase.RELEASE, Phase.TORQUE):
            slip = inp.omega_in(shaft_of(p.gear)) - inp.omega_in(shaft_of(p.target))
            if slip <= 0.0:
                return
            s.slip_ref = slip
            s.slip_rate = slip / (laws.inertia_time_s(inp.app, cal) * cal.limp.inertia_time_factor)
            s.limp_hold_nm = 0.0
        elif p.phase is not Phase.INERTIA or s.slip_rate <= 0.0 or s.slip_ref * s.inertia_slip_sign <= 0.0:
            return
        else:
            s.limp_hold_nm = p.integ           # what the phase's PI had learned stays
        p.limp_hold_s = abs(s.slip_ref) / s.slip_rate + 5.0 * cal.shift.ease_time_s   # at most
        s.limp_shaft_accel = self.signals.s.shaft_accel[shaft_of(p.target) - 1]

    def _limp_inertia_step(self, inp: TcmInputs, gear: int, dt: float) -> None:
        """One cycle of the open-loop inertia phase (_limp_inertia_hold): the on-coming's torque
        is what takes the engine along the slip reference (eq. 3.1 with the reference's
        acceleration, no feedback), until the reference has crossed zero."""
        s, p, cal = self.s, self.p, self.cal
        prev = s.slip_ref
        s.slip_ref, dslip = laws.slip_reference_step(s.slip_ref, s.slip_rate, dt, cal)
        p.limp_hold_s = max(p.limp_hold_s - dt, 0.0)
        if prev * s.slip_ref <= 0.0:
            p.limp_hold_s = 0.0                          # the reference is through: clamp from here
        # the shaft's acceleration through the launch's final-approach filter: its ringing fed
        # straight into an open-loop force would step the force
        s.limp_shaft_accel = laws.low_pass(s.limp_shaft_accel, self.signals.s.shaft_accel[shaft_of(gear) - 1], dt,
                                           cal.launch.close_accel_filter_s)
        accel_ref = dslip + s.limp_shaft_accel
        t_on = laws.controlling_clutch_torque_nm(inp.torque_engine_nm, accel_ref, 0.0, s.limp_hold_nm, cal)
        self._set_force(gear, min(self.adaptation.force_for_torque(gear, t_on, 1.0), cal.shift.oncoming_force_limit_n))

    def _hold_target(self) -> None:
        """A shift handed over to its target without slip control: the target is the gear, DRIVE
        clamps its clutch and opens the off-going."""
        p = self.p
        p.gear = p.target
        p.kind = ShiftType.NONE
        p.t_since_shift_s = 0.0
        p.aborted_shifts += 1
        self._enter(Phase.DRIVE)

    def _abort(self) -> None:
        """The shift is given up: back to DRIVE in the gear it left."""
        p = self.p
        p.aborted_shifts += 1
        p.target = p.gear
        p.kind = ShiftType.NONE
        p.t_since_shift_s = 0.0
        self._enter(Phase.DRIVE)
