"""The coast engagement: D with the pedal and the brake off, the car rolling with its clutches open
(the lever back from N at speed, a clutch let go by lost commands, a TCM restart), the rolling
gear's clutch pulls the engine up to its shaft and the car coasts on in gear (engine braking,
fuel cut). It runs as the LAUNCH phase (``p.coast_engage``), entered from STANDSTILL: a part of
launch control (:class:`tcm.launch.LaunchControl` derives from :class:`CoastEngagement`), in its
own module to be read on its own; its slip path is in the launch's state.
"""
from __future__ import annotations

from dbc.enums import ShiftType

from . import laws
from .inputs import TcmInputs
from .phase import PhaseControl
from .schedule import shaft_of
from .state import Phase

RAD_S_PER_RPM = laws.RAD_S_PER_RPM


class CoastEngagement(PhaseControl):
    """The coast engagement (calibration [coast_engage]), launch control's."""

    def _coast_engage_wanted(self, inp: TcmInputs, g: int) -> bool:
        """Pedal off in STANDSTILL, the car rolling in ``g`` with its clutch open and the engine at
        or below g's shaft, fast enough (calibration [coast_engage]): g's clutch is to pull the
        engine up, as a coast runs in gear. Not braking (the stall guard's zone), not in reverse or
        limp-home (no slip control), and only with g's slip known and its clutch following."""
        p, c = self.p, self.cal.coast_engage
        if not c.enabled or inp.brake_pressed or p.reverse or p.creeping or not 1 <= g <= 6 \
                or not self._coast_engage_can_run(inp, g):
            return False
        w_shaft = inp.omega_in(shaft_of(g))
        return (inp.v_vehicle_m_s * 3.6 >= c.min_kmh and w_shaft >= c.min_shaft_rpm * RAD_S_PER_RPM
                and inp.omega_engine_rad_s <= w_shaft)

    def _coast_engage_can_run(self, inp: TcmInputs, g: int) -> bool:
        """What a coast engagement needs to begin and to go on: slip control (no limp-home, the
        engine running and measured, g's slip known) and g's clutch following its command."""
        return (not self.protection.s.limp and inp.engine_valid and inp.engine_running and self.signals.slip_known(inp, g)
                and not self.protection.not_following(g))

    def _begin_coast_engage(self, inp: TcmInputs, g: int) -> None:
        """The coast engagement's slip path: the launch's minimum-jerk final approach (eq. 4.2,
        laws.final_approach_reference) from the slip there is, at rest relative to the shaft, over
        the time that keeps the engine's own acceleration within coast_engage.inertia_torque_nm
        (the quintic's peak rate is 1.875 x slip / time)."""
        s, p, c = self.s, self.p, self.cal.coast_engage
        self._enter(Phase.LAUNCH)
        p.coast_engage = True
        s.close_t_s = 0.0
        s.close_slip0 = inp.omega_in(shaft_of(g)) - inp.omega_engine_rad_s     # >= 0: engine below
        t = 1.875 * self.cal.model.engine_inertia_kgm2 * s.close_slip0 / c.inertia_torque_nm
        s.close_duration_s = min(max(t, c.time_min_s), c.time_max_s)
        s.slip_ref = -s.close_slip0

    def _coast_engage_step(self, inp: TcmInputs, dt: float) -> None:
        """One cycle of the coast engagement: g's clutch takes the engine up along the slip path
        (eq. 3.1 solved for the clutch torque, as an inertia phase's controlling clutch, with its
        slip PI), and once locked FINISH clamps it and DRIVE coasts on. The shaft slowing below
        coast_engage.abort_shaft_rpm, the slip no longer known, limp-home or the clutch not
        following: open again (STANDSTILL ramps the force out)."""
        s, p, cal = self.s, self.p, self.cal
        g = p.gear
        h = shaft_of(g)
        if inp.omega_in(h) < cal.coast_engage.abort_shaft_rpm * RAD_S_PER_RPM or not self._coast_engage_can_run(inp, g):
            self._enter(Phase.STANDSTILL)
            return
        self._select(self.strategy.preselect_beside(g))
        slip = self._slip(inp, g)                       # < 0: the engine below its shaft
        s.close_t_s += dt
        way, rate = laws.final_approach_reference(s.close_t_s, s.close_slip0, 0.0, s.close_duration_s, cal)
        s.slip_ref = -way
        accel_ref = self.signals.s.shaft_accel[h - 1] - rate         # the engine's: the shaft's plus the slip's rise
        if cal.intervention.enabled:
            # the pedal came mid-way: a clutch cannot hold back an engine below its shaft, so the
            # engine gets what its own acceleration along the path needs and no more (a cut, ramped
            # out after the lock by Protection.torque_cut); handed to the launch's engine-speed
            # control instead, the clutch would let go and then catch a free-flaring engine at the
            # shaft. Pedal off: no cut (one left from a lift mid-way would ramp out only with the
            # next pedal, at its pace, holding that pedal's torque back)
            demand = max(inp.torque_demand_nm, 0.0)
            self.cmd.cut = max(0.0, demand - cal.model.engine_inertia_kgm2 * max(accel_ref, 0.0))
        err = slip - s.slip_ref
        _, p.integ = laws.pi_step(err, p.integ, 0.0, cal.shift.slip_ki_nm_rad, dt, 40.0)
        torque = laws.controlling_clutch_torque_nm(inp.torque_engine_nm, accel_ref, err, p.integ, cal)
        # at most coast_engage.torque_margin x what the path needs at its peak, the engine's drag
        # with it: a frozen engine speed (the engine seems not to rise) would wind the PI up before
        # the freeze is confirmed, and the engine would be yanked up
        most = cal.coast_engage.torque_margin * (cal.coast_engage.inertia_torque_nm + max(-inp.torque_engine_nm, 0.0))
        force = min(self.adaptation.force_for_torque(g, max(torque, -most), slip), cal.shift.oncoming_force_limit_n)
        if slip > -cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
            force = max(force, self._force(g))          # at lock, or past it: never let go again
        self._set_force(g, force)
        if self._locked(slip, dt) or p.t_phase_s > cal.coast_engage.time_max_s + cal.shift.max_shift_time_s:
            self._enter(Phase.FINISH)
            p.target = g
            p.kind = ShiftType.NONE
