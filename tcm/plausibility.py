"""Speed-signal plausibility: the driveline's speed sensors checked against each other.

A message that arrives intact can still carry a wrong value (a stuck sensor behind a healthy
sender): no CRC or alive counter sees that. The TCM has five speeds of one driveline, tied by
known ratios whenever a gear is engaged or a clutch locked, so each can be checked against the
others:

=====================  =========================  ==========================================
check                  sensors it ties            holds when
=====================  =========================  ==========================================
``engine_vs_input``    engine, locked shaft       a clutch is surely locked (:func:`clutch_holds`)
``input1_vs_output``   input shaft 1, output      a forward/reverse gear is engaged on P1
``input2_vs_output``   input shaft 2, output      a gear is engaged on P2
``vehicle_vs_output``  ABS vehicle speed, output  always (same wheel speed, rigid final drive)
``engine_moves``       engine                     a clutch slips with torque: fails only (below)
``engine_idle``        engine                     the ECM's idle governor on, both clutches
                                                  open: passes only, in the idle band
=====================  =========================  ==========================================

``engine_moves`` is the one check that ties a speed to the torques, not to another speed: with
every clutch that carries force slipping, J_e x the engine's acceleration is its torque less the
clutches' (each its actual force x the slipping k-factor x its learned friction, against its slip).
A value that stays bit-identical from one new sample to the next while that acceleration should
have moved the engine by more than ``plausibility.frozen_engine_move_rpm`` is frozen (a stuck
sensor, a sender repeating its last value; samples whose acceleration is within the model's error,
``frozen_engine_min_accel_rad_s2``, move nothing, so a model residual held for long, as in a
launch held at idle on a climb, does not sum to a freeze): in a shift no other check can see it,
since no clutch is locked, and the shift's slip control would act on a speed that does not move,
clamping the on-coming to its limit. It never passes: a changing value proves nothing, and a
passing check would clear the engine of ``engine_vs_input``'s blame.

``engine_idle`` lets a failed engine sensor heal at rest: ``engine_vs_input`` needs a locked clutch,
and without a plausible engine speed no launch can be controlled, so an engine speed that froze
for a moment with the car coming to rest would strand it for good. Idling with both clutches open, the engine turns
at the ECM's idle set-point; a reading in ``plausibility.idle_min_rpm``..``idle_max_rpm`` there
passes (one outside proves nothing: the governor may still be bringing it down).

A check runs only when one of its two speeds is above the calibrated minimum (at standstill every
sensor reads zero, a stuck-at-zero one too: no information). Blame, single-fault: the sensor that
is common to every failing check and absent from every passing one that is tighter than the
failing residuals (a passing check bounds its two sensors' error by its tolerance, so it clears them
of a larger residual only: the ABS check's 6 km/h cannot clear the output of a shaft check's 10 %
at 25 km/h); a failing check explained by a sensor already confirmed bad is set aside, so a second
fault is found too. If no single sensor is to blame nothing is blamed (the debounce waits).

Debounce per sensor, time based: +dt while blamed, -dt while cleared (down to 0), confirmed
*failed* at the debounce time; a failed sensor heals after it passed its checks for ``heal_s``
without interruption (a frozen value that the real speed only sweeps through never heals).

Substitutes for a failed sensor come from the redundant ones (:mod:`tcm.substitutes`).

The engine's torque signal has no redundant sensor, but the same frame carries the driver's
demand, which the engine follows within its lag whenever nothing else acts on it (no idle
governor, no torque intervention of the ECM's, no request of the TCM's just now):
:func:`torque_check`, debounced as a sensor (``engine_torque``), with the demand as its substitute.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from . import thermal
from .calibration import Calibration
from .inputs import TcmInputs
from .schedule import shaft_of

RAD_S_PER_RPM = 2.0 * math.pi / 60.0
SENSORS = ("engine", "input1", "input2", "output", "vehicle")
SHAFT_SENSORS = frozenset(("input1", "input2", "output"))   # the three speeds of HIL_ShaftSpeeds
REVERSE = 7
_TORQUE_FAILED = frozenset(("engine_torque",))


class Check(NamedTuple):
    """One check's outcome, with its residual and tolerance relative to the larger of its two speeds
    (:func:`blame` weighs a passing check against a failing one by them; a check on no residual,
    ``engine_moves`` and ``engine_idle``, keeps the defaults: its failure is cleared by any passing
    check, its pass clears against any failure). (A NamedTuple: immutable like a frozen dataclass,
    and built without its per-field ``object.__setattr__`` -- the TCM builds up to four every 10 ms.)"""
    name: str
    sensors: frozenset[str]
    ok: bool
    resid_rel: float = math.inf
    tol_rel: float = 0.0


#: (name, the two sensors) of each check; the input-shaft ones by shaft
_INPUT_VS_OUTPUT = {h: (f"input{h}_vs_output", frozenset((f"input{h}", "output"))) for h in (1, 2)}
_ENGINE_VS_INPUT = {h: ("engine_vs_input", frozenset(("engine", f"input{h}"))) for h in (1, 2)}
_VEHICLE_VS_OUTPUT = ("vehicle_vs_output", frozenset(("vehicle", "output")))
_ENGINE_MOVES = ("engine_moves", frozenset(("engine",)))
_ENGINE_IDLE = ("engine_idle", frozenset(("engine",)))


@dataclass
class Debounce:
    fail_s: float = 0.0
    heal_s: float = 0.0
    failed: bool = False


@dataclass
class PlausibilityState:
    sensors: dict[str, Debounce] = field(default_factory=lambda: {n: Debounce() for n in SENSORS})
    input_sub_rad_s: list[float] = field(default_factory=lambda: [0.0, 0.0])   # last substitutes
    output_sign: float = 1.0           # the direction of travel, for the ABS speed (a magnitude)
    v_signed_m_s: float = 0.0          # the output speed in use x r, signed (track_direction)
    direction_t_s: float | None = None
    torque: Debounce = field(default_factory=Debounce)   # EngineTorqueActual against the demand
    engine_known: bool = True          # the engine speed in use is measured or substituted
    engine_last: tuple[float, float] | None = None   # (receive time, value) of the last engine sample
    engine_frozen_move_rad_s: float = 0.0  # how far the clutches should have moved the engine since
                                       # its value last changed (engine_moves_check)
    output_known: bool = True          # the output speed in use is measured or substituted (the
                                       # engaged input shafts then are too: output x ratio)

    def failed(self, sensor: str) -> bool:
        return self.sensors[sensor].failed

    def failed_set(self) -> frozenset[str]:
        out = frozenset(n for n, d in self.sensors.items() if d.failed)
        return out | _TORQUE_FAILED if self.torque.failed else out

    def pending(self) -> bool:
        """A sensor is blamed but not yet confirmed: the speeds disagree, which one is right is
        not known yet."""
        return any(d.fail_s > 0.0 and not d.failed for d in self.sensors.values())


# ---- ratios ---------------------------------------------------------------------------------

def input_per_output(gear: int, cal: Calibration) -> float | None:
    """Input-shaft speed per output-shaft (S1) speed with ``gear`` engaged (magnitude), or None
    for no gear (neutral, synchronizing). Reverse turns the output backwards (see the sign rule in
    :func:`substitute_speeds`)."""
    g = cal.gearbox
    if 1 <= gear <= 6:
        return g.overall_ratio[gear - 1] / g.final_drive_s1
    if gear == REVERSE:
        return g.overall_ratio_reverse / g.final_drive_s1
    return None


# ---- the checks -------------------------------------------------------------------------------

def _residual(a: float, b: float, tol_abs: float, tol_frac: float) -> tuple[float, float, float]:
    """(|a - b|, the tolerance: the absolute one or the relative one of the larger speed, that
    larger speed) of two measurements of one speed."""
    m = max(abs(a), abs(b))
    return abs(a - b), max(tol_abs, tol_frac * m), m


def agree(a: float, b: float, tol_abs: float, tol_frac: float) -> bool:
    """Two measurements of one speed agree within an absolute or relative tolerance."""
    resid, tol, _ = _residual(a, b, tol_abs, tol_frac)
    return resid <= tol


def _compare(spec: tuple[str, frozenset[str]], a: float, b: float, tol_abs: float, tol_frac: float) -> Check:
    """The check ``spec`` on two measurements of one speed (:func:`agree`), with its residual and
    tolerance relative to the larger one (which a check only runs above a minimum speed)."""
    resid, tol, m = _residual(a, b, tol_abs, tol_frac)
    return Check(spec[0], spec[1], resid <= tol, resid / m, tol / m)


def clutch_holds(force_actual_n: float, engine_torque_nm: float, cal: Calibration,
                 friction_ratio: float = 1.0) -> bool:
    """A clutch this tightly clamped cannot slip: its static capacity (actual force x the TCM's
    static k-factor x its learned ``friction_ratio``) exceeds the engine torque by the margin, and
    it is at least at the minimum clamp force. Then engine and input shaft must turn together; a
    difference is a sensor error."""
    p = cal.plausibility
    capacity = force_actual_n * cal.clutch.torque_per_force_static_nm_n * friction_ratio
    return force_actual_n >= cal.clutch.clamp_force_min_n and capacity >= p.lock_capacity_margin * abs(engine_torque_nm)


def speed_checks(inp: TcmInputs, locked_gear: int | None, cal: Calibration) -> list[Check]:
    """The checks that can run now, on the raw (unsubstituted) speeds."""
    p = cal.plausibility
    w_min = p.min_speed_rpm * RAD_S_PER_RPM
    out: list[Check] = []
    if not inp.shafts_valid:
        return out
    w_out = abs(inp.omega_out_rad_s)
    if inp.feedback_valid:
        for h in (1, 2):
            r = input_per_output(inp.sync(h), cal)
            if r is None:
                continue
            w_in, w_ref = inp.omega_in(h), w_out * r
            if max(w_in, w_ref) >= w_min:
                out.append(_compare(_INPUT_VS_OUTPUT[h], w_in, w_ref, p.shaft_tol_rpm * RAD_S_PER_RPM, p.shaft_tol_frac))
    if inp.engine_valid and locked_gear is not None:
        h = shaft_of(locked_gear)
        w_e, w_in = inp.omega_engine_rad_s, inp.omega_in(h)
        if max(w_e, w_in) >= w_min:
            out.append(_compare(_ENGINE_VS_INPUT[h], w_e, w_in, p.engine_tol_rpm * RAD_S_PER_RPM, p.engine_tol_frac))
    if inp.engine_valid and inp.engine_running and inp.idle_active and inp.feedback_valid \
            and inp.force_c1_n <= p.max_open_force_n and inp.force_c2_n <= p.max_open_force_n \
            and p.idle_min_rpm * RAD_S_PER_RPM <= inp.omega_engine_rad_s <= p.idle_max_rpm * RAD_S_PER_RPM:
        out.append(Check(*_ENGINE_IDLE, True))
    if inp.vehicle_valid:
        v, v_out = inp.v_vehicle_m_s, w_out * cal.vehicle.output_radius_m_per_rad
        if max(v, v_out) >= p.min_vehicle_kmh / 3.6:
            out.append(_compare(_VEHICLE_VS_OUTPUT, v, v_out, p.vehicle_tol_kmh / 3.6, p.vehicle_tol_frac))
    return out


def engine_moves_check(st: PlausibilityState, inp: TcmInputs, friction_ratio: tuple[float, float],
                       cal: Calibration) -> Check | None:
    """The failing ``engine_moves`` check once the engine's value has stayed frozen while the
    clutches should have moved it by frozen_engine_move_rpm (module text), else None. Advanced
    on each new engine sample (a frame not renewed is no sample)."""
    p = cal.plausibility
    rx = inp.engine_rx_s
    if not (inp.engine_valid and inp.engine_running and inp.feedback_valid and inp.shafts_valid) or rx is None:
        st.engine_last, st.engine_frozen_move_rad_s = None, 0.0
        return None
    last = st.engine_last
    if last is None or rx != last[0]:
        w_e = inp.omega_engine_rad_s
        if last is None or w_e != last[1]:
            st.engine_frozen_move_rad_s = 0.0
        else:
            a = _engine_accel_slipping(inp, friction_ratio, cal)
            if a is None:
                st.engine_frozen_move_rad_s = 0.0
            elif abs(a) > p.frozen_engine_min_accel_rad_s2:
                st.engine_frozen_move_rad_s += abs(a) * (rx - last[0])
        st.engine_last = (rx, w_e)
    if st.engine_frozen_move_rad_s >= p.frozen_engine_move_rpm * RAD_S_PER_RPM:
        return Check(*_ENGINE_MOVES, False)
    return None


def _engine_accel_slipping(inp: TcmInputs, friction_ratio: tuple[float, float], cal: Calibration) -> float | None:
    """The engine's acceleration [rad/s^2] if every clutch that carries force slips (its torque then
    follows from its force), None if one may be locked (the engine then turns with its shaft). A
    clutch whose static capacity is below the engine's torque cannot be locked, whatever the
    speeds say: the engine overpowers it (in a power-on downshift's flare a frozen value may sit
    within the tolerance of the off-going's shaft while the engine flares on)."""
    p, c = cal.plausibility, cal.clutch
    w_e, t_e = inp.omega_engine_rad_s, inp.torque_engine_nm
    torque = t_e
    for h in (1, 2):
        force = inp.force(h)
        if force <= p.max_open_force_n:
            continue
        slip = w_e - inp.omega_in(h)
        if agree(w_e, inp.omega_in(h), p.engine_tol_rpm * RAD_S_PER_RPM, p.engine_tol_frac):
            if force * c.torque_per_force_static_nm_n * friction_ratio[h - 1] >= abs(t_e):
                return None
            slip = t_e                             # overpowered: it slips the engine's way
        torque -= math.copysign(thermal.clutch_torque_estimate_nm(force, cal, friction_ratio[h - 1]), slip)
    return torque / cal.model.engine_inertia_kgm2


def blame(checks: list[Check], known_bad: frozenset[str]) -> tuple[str | None, frozenset[str], frozenset[str]]:
    """(the one sensor to blame or None, the sensors cleared by a passing check, the sensors in a
    failing check).

    A passing check clears its sensors of the blame only where it is tighter than the failing
    checks' residuals: it bounds its sensors' error by its tolerance, so a sensor it passed can
    explain a residual no larger than that: the loose ABS check may still pass a frozen output
    speed that the tighter shaft checks fail on, and clearing the output on it would blame the
    healthy input shafts instead."""
    cleared = frozenset().union(*(c.sensors for c in checks if c.ok))
    implicated = frozenset().union(*(c.sensors for c in checks if not c.ok))
    failing = [c for c in checks if not c.ok and not (c.sensors & known_bad)]
    if not failing:
        return None, cleared, implicated
    resid = min(c.resid_rel for c in failing)
    clearing = frozenset().union(*(c.sensors for c in checks if c.ok and c.tol_rel < resid))
    common = frozenset.intersection(*(c.sensors for c in failing)) - clearing
    return (next(iter(common)) if len(common) == 1 else None), cleared, implicated


def debounce_step(d: Debounce, blamed: bool, cleared: bool, implicated: bool, dt: float,
                  debounce_s: float, heal_s: float) -> None:
    """One step of a sensor's fail/heal debounce (see the module text)."""
    if not d.failed:
        if blamed:
            d.fail_s += dt
            if d.fail_s >= debounce_s - 1e-9:     # confirmed only while blamed (a 0 s debounce too)
                d.failed, d.heal_s = True, 0.0
        elif cleared:
            d.fail_s = max(0.0, d.fail_s - dt)
        return
    if implicated:
        d.heal_s = 0.0
    elif cleared:
        d.heal_s += dt
        if d.heal_s >= heal_s - 1e-9:
            d.failed, d.fail_s, d.heal_s = False, 0.0, 0.0


def debounce_time_s(sensor: str, cal: Calibration) -> float:
    p = cal.plausibility
    if sensor == "engine":
        return p.debounce_engine_s
    return p.debounce_vehicle_s if sensor == "vehicle" else p.debounce_shaft_s


def monitor_step(st: PlausibilityState, inp: TcmInputs, locked_gear: int | None, dt: float,
                 cal: Calibration, friction_ratio: tuple[float, float] = (1.0, 1.0)) -> list[Check]:
    """Run the checks on the raw speeds and advance every sensor's debounce. ``friction_ratio``:
    the clutches' learned friction (C1, C2), for ``engine_moves``."""
    checks = speed_checks(inp, locked_gear, cal)
    frozen = engine_moves_check(st, inp, friction_ratio, cal)
    if frozen is not None:
        checks.append(frozen)
    culprit, cleared, implicated = blame(checks, st.failed_set())
    heal_s = cal.plausibility.heal_s
    for name, d in st.sensors.items():
        if d.failed or d.fail_s > 0.0 or name == culprit:   # else the step changes nothing
            debounce_s = debounce_time_s(name, cal)
            if frozen is not None and name == "engine":       # the frozen move was the debounce
                debounce_s = min(debounce_s, cal.plausibility.debounce_frozen_engine_s)
            debounce_step(d, name == culprit, name in cleared, name in implicated, dt, debounce_s, heal_s)
    return checks


def torque_check(inp: TcmInputs, request_free_s: float, cal: Calibration) -> bool | None:
    """EngineTorqueActual agrees with EngineTorqueDriverDemand within torque_tol_nm or
    torque_tol_frac of the demand; None when the check cannot run (engine data lost, engine
    stopped, its idle governor or a torque intervention at work, or a TCM torque request less
    than request_settle_s ago: each moves the actual off the demand by design)."""
    p = cal.plausibility
    if not inp.engine_valid or not inp.engine_running or inp.idle_active or inp.intervention_active \
            or request_free_s < p.request_settle_s:
        return None
    demand = inp.torque_demand_nm
    return abs(inp.torque_engine_nm - demand) <= max(p.torque_tol_nm, p.torque_tol_frac * abs(demand))


def torque_step(st: PlausibilityState, inp: TcmInputs, request_free_s: float, dt: float,
                cal: Calibration) -> None:
    """Advance the torque signal's debounce by :func:`torque_check` (fails at debounce_torque_s,
    heals after heal_s of agreement)."""
    ok = torque_check(inp, request_free_s, cal)
    if ok is not None:
        debounce_step(st.torque, not ok, ok, not ok, dt, cal.plausibility.debounce_torque_s,
                      cal.plausibility.heal_s)
