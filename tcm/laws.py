"""Control laws: small pure functions of (inputs, state, calibration). No I/O, no globals.

Clutch laws work in clutch-torque terms and convert to normal force through the TCM's k-factor,
as a production TCM does (torque-based clutch control); the speed feedback corrects what the
k-factor gets wrong.
"""
from __future__ import annotations

import math

from .calibration import Calibration, interp

RAD_S_PER_RPM = 2.0 * math.pi / 60.0


def rate_limit(value: float, target: float, rate_up: float, rate_down: float, dt_s: float) -> float:
    if target > value:
        return min(target, value + rate_up * dt_s)
    return max(target, value - rate_down * dt_s)


def filtered_derivative(accel: float, w: float, w_prev: float, gap_s: float, filter_s: float) -> float:
    """One step of a first-order filtered derivative of a speed sampled ``gap_s`` after the last:
    the raw difference quotient, weighted gap / (filter time constant + gap)."""
    return accel + gap_s / (filter_s + gap_s) * ((w - w_prev) / gap_s - accel)


def low_pass(y: float, x: float, dt_s: float, tau_s: float) -> float:
    """One step of a first-order low-pass of x with time constant tau_s (exact for x held)."""
    return x + (y - x) * math.exp(-dt_s / tau_s) if tau_s > 0.0 else x


def pi_step(err: float, integ: float, kp: float, ki: float, dt_s: float, limit: float) -> tuple[float, float]:
    """One PI step with the integrator clamped to +-limit (anti-windup). Returns (output, integ)."""
    integ = min(max(integ + ki * err * dt_s, -limit), limit)
    return kp * err + integ, integ


def force_for_torque_n(torque_nm: float, slip_rad_s: float, cal: Calibration, friction_ratio: float = 1.0) -> float:
    """Normal force that makes a slipping clutch transmit torque_nm (sign from the slip).

    A clutch can only transmit torque in the direction of its slip: a request of the other sign
    gives zero force. ``friction_ratio``: the clutch's learned friction against the calibrated
    k-factor (:func:`friction_ratio_step`; 1 without adaptation).
    """
    if slip_rad_s < 0.0:
        torque_nm = -torque_nm
    return max(0.0, torque_nm) / (cal.clutch.torque_per_force_slip_nm_n * friction_ratio)


def clamp_force_n(torque_nm: float, cal: Calibration, friction_ratio: float = 1.0) -> float:
    """Holding force of a locked clutch: the torque times a margin, within the actuator window."""
    c = cal.clutch
    f = c.clamp_margin * max(abs(torque_nm), 0.0) / (c.torque_per_force_static_nm_n * friction_ratio)
    return min(max(f, c.clamp_force_min_n), c.clamp_force_max_n)


def friction_ratio_step(ratio: float, torque_impulse_nm_s: float, force_impulse_n_s: float, window_s: float,
                        cal: Calibration) -> float:
    """One window of the friction adaptation of a clutch that slipped alone: the torque it
    transmitted over the window (``torque_impulse_nm_s``: the engine's torque integrated, less
    J_e x the engine's change of speed, in the direction of the slip) over its actual force
    integrated is its k-factor; the learned ratio to the calibrated one moves towards that as a
    first-order filter over adaptation.time_constant_s of such windows, within
    adaptation.ratio_min..ratio_max. The engine's speed change, not its filtered derivative: no
    lag, however fast the engine is pulled down. The ratio scales the slipping and the static
    k-factor alike: one facing, one friction coefficient."""
    a = cal.adaptation
    measured = torque_impulse_nm_s / (force_impulse_n_s * cal.clutch.torque_per_force_slip_nm_n)
    ratio = low_pass(ratio, measured, window_s, a.time_constant_s)
    return min(max(ratio, a.ratio_min), a.ratio_max)


def sync_fork_force_n(nothing_waits: bool, cal: Calibration) -> float:
    """Shift-fork force for the synchronizers: gentle for a preselection no shift waits for (its
    cone torque is reacted at the wheels and felt), the shift's force when a shift or the driver
    waits for the gear (0: the actuator's full force)."""
    g = cal.gearbox
    return g.preselect_sync_force_n if nothing_waits else g.shift_sync_force_n


def launch_target_speed_rad_s(app: float, cal: Calibration) -> float:
    """Constant engine speed of eq. 4.1 as a function of the pedal (table instead of fuzzy logic)."""
    return interp(100.0 * app, cal.launch.target_app_pct, cal.launch.target_speed_rpm) * RAD_S_PER_RPM


def launch_speed_reference(w_ref: float, target: float, dt_s: float, cal: Calibration,
                           accel_max_rad_s2: float = math.inf, descent_rad_s2: float = 0.0) -> float:
    """Engine speed reference of the launch's first part (eq. 4.1), one step: it rises (or falls)
    at ``a`` to ``target``, the APP-dependent constant speed (:func:`launch_target_speed_rad_s`),
    and holds it. The last ``target_approach_s`` of
    the way it eases in exponentially: a reference whose acceleration stops dead at the target
    would step the feed-forward's J_e dw/dt, and the clutch torque with it. A rise is also no
    faster than ``accel_max_rad_s2``: what the engine can do (its torque less the clutch's floor,
    over J_e); a fall at least as fast as ``descent_rad_s2`` (a flared engine brought down onto its
    shaft in a re-engagement)."""
    step = cal.launch.engine_accel_rad_s2 * dt_s
    if w_ref < target:
        step = min(step, accel_max_rad_s2 * dt_s)
    else:
        step = max(step, descent_rad_s2 * dt_s)
    tau = cal.launch.target_approach_s
    if tau > 0.0:
        step = min(step, abs(target - w_ref) * -math.expm1(-dt_s / tau))
    return min(target, w_ref + step) if w_ref < target else max(target, w_ref - step)   # eq. 4.1


def final_approach_duration_s(slip_rad_s: float, slip_rate_rad_s2: float, cal: Calibration) -> float:
    """Duration of the launch's final approach (eq. 4.2) down to close_near_rpm: the time the slip
    takes to get there if its rate goes evenly from what it is when the approach begins to
    -close_end_rate_rpm_s, within close_time_min_s .. close_time_s. The minimum-jerk path of
    :func:`final_approach_reference` has about its least peak torque rate over that time, and
    stays monotonic. 0 when the slip is at close_near_rpm or below already."""
    c = cal.launch
    way = slip_rad_s - c.close_near_rpm * RAD_S_PER_RPM
    if way <= 0.0:
        return 0.0
    rates = max(-slip_rate_rad_s2, 0.0) + c.close_end_rate_rpm_s * RAD_S_PER_RPM
    return min(max(2.0 * way / rates, c.close_time_min_s), c.close_time_s)


def final_approach_reference(t_s: float, slip0_rad_s: float, rate0_rad_s2: float, duration_s: float,
                             cal: Calibration) -> tuple[float, float]:
    """Slip reference of the launch's final approach ``t_s`` after it began, and its rate.

    Over ``duration_s`` the minimum-jerk (quintic) path from the slip, its rate and zero slip
    acceleration at the start to close_near_rpm, falling at close_end_rate_rpm_s, with zero slip
    acceleration; then on at that rate to close_past_rpm below zero (or the start's slip, if
    lower), and held there: the clutch locks whenever the shaft's ringing (+-20-40 rpm) brings the
    two speeds together. The engine's acceleration reference is the shaft's plus this rate:
    continuous as the approach begins (no step in the clutch torque), and short of the shaft's at
    the lock only by the end rate (the lock's torque step J_e times it: 6.3 N m at 300 rpm/s).
    An approach that begins at close_near_rpm or below (``duration_s`` 0) is that tail alone.
    (The thesis's review, section 1.2.5, cites the same aim: an engine speed "accelerating with a
    linearly increasing acceleration in the last part of launching to obtain low jerk intensity at
    the synchronization moment", Zhao, Chen, Zhen and Yang 2014.)"""
    c = cal.launch
    rate_end = -c.close_end_rate_rpm_s * RAD_S_PER_RPM
    near = min(c.close_near_rpm * RAD_S_PER_RPM, slip0_rad_s)
    if t_s >= duration_s:
        floor = min(-c.close_past_rpm * RAD_S_PER_RPM, slip0_rad_s)
        slip = near + rate_end * (t_s - duration_s)
        return (slip, rate_end) if slip > floor else (floor, 0.0)
    big_t = duration_s
    a = near - slip0_rad_s - rate0_rad_s2 * big_t    # the way left beyond what the start's rate covers
    b = (rate_end - rate0_rad_s2) * big_t            # and the rate's change, over big_t
    c3 = (10.0 * a - 4.0 * b) / big_t ** 3
    c4 = (-15.0 * a + 7.0 * b) / big_t ** 4
    c5 = (6.0 * a - 3.0 * b) / big_t ** 5
    t = t_s
    slip = slip0_rad_s + t * (rate0_rad_s2 + t * t * (c3 + t * (c4 + t * c5)))
    rate = rate0_rad_s2 + t * t * (3.0 * c3 + t * (4.0 * c4 + t * 5.0 * c5))
    return slip, rate


def launch_torque_cap_nm(omega_engine_rad_s: float, torque_engine_nm: float, cal: Calibration) -> float:
    """The most the launch floor's roll-back integral may make the clutch take: the engine's
    torque, plus lug_gain_nm_s_rad per rad/s the engine turns above lug_engine_rpm (less, below
    it). Taking more than the engine gives pulls it down, towards a stall, so the floor's pull
    ends at lug_engine_rpm; above it the engine may be asked for more than it gives now, which its
    idle governor answers as the speed droops (capped at the engine's torque itself, a light pedal
    on a steep climb would let the car roll back with the governor's reserve unused)."""
    c = cal.launch
    return torque_engine_nm + c.lug_gain_nm_s_rad * (omega_engine_rad_s - c.lug_engine_rpm * RAD_S_PER_RPM)


def _proportional_floor_nm(v_fwd_m_s: float, cal: Calibration) -> float:
    """The launch floor without its integral: the creep torque, plus rollback_gain_nm_s_m per m/s
    rolled against the gear's direction (``v_fwd_m_s`` < 0)."""
    return cal.launch.min_torque_nm + cal.launch.rollback_gain_nm_s_m * max(0.0, -v_fwd_m_s)


def launch_min_torque_nm(v_vehicle_m_s: float, reverse: bool, cal: Calibration, rollback_nm: float = 0.0,
                         torque_cap_nm: float = math.inf) -> float:
    """Least launch clutch torque: the creep torque while the car is slow, plus a correction for
    rolling against the selected direction (a hill start): proportional to the roll-back speed, and
    ``rollback_nm``, its integral (:func:`rollback_hold_step`), which raises the floor only up to
    ``torque_cap_nm`` (:func:`launch_torque_cap_nm`: no stall). Above ``hold_kmh`` it fades
    out over ``hold_fade_kmh`` (a step there would make the clutch chatter); nothing once it moves off."""
    v_fwd = -v_vehicle_m_s if reverse else v_vehicle_m_s
    over_kmh = v_fwd * 3.6 - cal.launch.hold_kmh
    fade = cal.launch.hold_fade_kmh
    if over_kmh >= fade:
        return 0.0
    floor = _proportional_floor_nm(v_fwd, cal)
    floor = max(floor, min(floor + rollback_nm, torque_cap_nm))
    return floor if over_kmh <= 0.0 else floor * (1.0 - over_kmh / fade)


def rollback_hold_step(rollback_nm: float, v_vehicle_m_s: float, reverse: bool, dt_s: float,
                       cal: Calibration, torque_cap_nm: float = math.inf, behind_m: float = 0.0) -> float:
    """The roll-back correction's integral, one step: the integral of the speed against the
    selected direction beyond +-rollback_deadband_kmh, never below 0. It grows while the car rolls
    back, so the launch floor comes to hold the slope (the proportional term alone holds it only
    while the car rolls: at ~1 km/h on a 15 % climb); it shrinks as the car moves off, so a floor
    grown while the car rolled back freely before the launch (the torque that stopped it, not the
    slope's) does not hold the engine down, nor vanish in a step at hold_kmh.

    It grows no further than :func:`launch_min_torque_nm` lets it act: up to ``torque_cap_nm``
    above the proportional floor: unbounded, it would wind up while the engine cannot give the
    slope's torque, and the idle governor's boost as the engine is dragged down to idle would let
    it clamp the clutch at once (the car surges, the floor fades, it rolls back: the launch
    hunts).

    The speed deadband holds only until the car is ``behind_m`` (how far it rolled back since the
    launch began) rollback_deadband_m or more behind: from there every backward speed counts (with
    the deadband alone the hold would settle just inside it, the car drifting back slowly for as
    long as the pedal stays); the twitch the deadband is there for moves the car a few
    millimetres."""
    v_fwd = -v_vehicle_m_s if reverse else v_vehicle_m_s
    db = cal.launch.rollback_deadband_kmh / 3.6
    if behind_m >= cal.launch.rollback_deadband_m and v_fwd < 0.0:
        db = 0.0
    if -v_fwd > db:
        room = torque_cap_nm - _proportional_floor_nm(v_fwd, cal)
        if rollback_nm >= room:
            return rollback_nm                  # held, not shrunk: the cap dips with the engine's torque
        return min(rollback_nm + cal.launch.rollback_ki_nm_m * (-v_fwd - db) * dt_s, room)
    if v_fwd > db:
        return max(0.0, rollback_nm - cal.launch.rollback_ki_nm_m * (v_fwd - db) * dt_s)
    return rollback_nm


def slip_reference_step(slip_ref: float, rate: float, dt_s: float, cal: Calibration) -> tuple[float, float]:
    """Inertia-phase slip trajectory, one step: a ramp toward zero at `rate` [rad/s^2], eased below
    ease_slip_rpm into an exponential approach that crosses zero (improved strategy, fig. 5.6).
    The step in which the ramp reaches ease_slip_rpm goes on eased for the rest of the step (so
    the deceleration reference, and the on-coming command with it, do not dip for a cycle).
    Works for positive slip (upshifts: engine pulled down) and negative
    slip (power-off downshifts: engine dragged up). Returns (new slip_ref, d slip_ref / dt).
    """
    ease = cal.shift.ease_slip_rpm * RAD_S_PER_RPM
    sgn = 1.0 if slip_ref >= 0.0 else -1.0
    mag = abs(slip_ref)
    tau = cal.shift.ease_time_s
    beyond = 20.0 * RAD_S_PER_RPM               # aim past zero so the clutch really locks
    if mag > ease:
        new = mag - rate * dt_s
        if new < ease:                          # the ease begins within this step: the rest eased
            new = (ease + beyond) * math.exp(-(ease - new) / rate / tau) - beyond
    else:
        new = (mag + beyond) * math.exp(-dt_s / tau) - beyond
    new_ref = sgn * new
    return new_ref, (new_ref - slip_ref) / dt_s


def inertia_time_s(app: float, cal: Calibration) -> float:
    return interp(100.0 * app, cal.shift.inertia_app_pct, cal.shift.inertia_time_s)


def power_on_inertia_time_s(app: float, cal: Calibration) -> float:
    """The time for the pedal of an inertia phase the on-coming leads under power (a power-on
    upshift's, a power-on downshift's after its flare): shorter with torque intervention, whose cut
    or blip lets the clutch move the engine faster. (A hot clutch shortens a shift's further:
    _begin_inertia.)"""
    t_ip = inertia_time_s(app, cal)
    return t_ip * cal.intervention.inertia_time_factor if cal.intervention.enabled else t_ip


def downshift_flare_time_s(app: float, cal: Calibration) -> float:
    """The time for the pedal of a power-on downshift's flare (its inertia phase first, the
    off-going holding the engine back): shorter with torque intervention, whose blip lets the
    engine flare faster."""
    t_ip = inertia_time_s(app, cal)
    return t_ip * cal.intervention.downshift_inertia_time_factor if cal.intervention.enabled else t_ip


def controlling_clutch_torque_nm(engine_torque_nm: float, engine_accel_ref: float, err_rad_s: float,
                                 integ: float, cal: Calibration) -> float:
    """Torque a clutch must take from the engine so the engine follows its acceleration reference
    (eq. 3.1 solved for the clutch torque), plus the PI correction."""
    return engine_torque_nm - cal.model.engine_inertia_kgm2 * engine_accel_ref \
        + cal.shift.slip_kp_nm_s_rad * err_rad_s + integ


def speed_limit_torque_nm(omega_engine_rad_s: float, cal: Calibration, max_rpm: float | None = None,
                          floor_nm: float = 0.0) -> float:
    """An engine speed limit as a torque limit: P governor, zero net torque at the maximum
    (limp-home's limp.engine_speed_max_rpm unless ``max_rpm`` is given), never below ``floor_nm``.
    A net limit of zero holds a free engine where it is; one below its friction is a fuel cut."""
    lp = cal.limp
    w_max = (lp.engine_speed_max_rpm if max_rpm is None else max_rpm) * RAD_S_PER_RPM
    return max(floor_nm, lp.speed_limit_gain_nm_s_rad * (w_max - omega_engine_rad_s))
