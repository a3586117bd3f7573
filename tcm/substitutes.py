"""Substitute speeds for the sensors tcm.plausibility found failed (or whose frame is lost), and
the output speed the over-speed guards use: what the redundant sensors of one driveline say.

- :func:`substitute_speeds`: the output shaft from an engaged input shaft or the ABS speed (signed
  by :func:`track_direction`), an input shaft from the output through its gear, the engine from
  the locked clutch's shaft, the vehicle speed from the output shaft;
- :func:`guard_output_speed_rad_s`: the highest estimate of the output speed from every sensor
  not confirmed bad, so a sensor stuck low can never make a downshift look safe;
- :func:`engine_speed_in_gear_rad_s`: the engine speed a gear would give at an output speed.
"""
from __future__ import annotations

from .calibration import Calibration
from .inputs import TcmInputs
from .plausibility import REVERSE, SHAFT_SENSORS, PlausibilityState, input_per_output
from .schedule import shaft_of


def track_direction(st: PlausibilityState, v_m_s: float, accel_m_s2: float, t_s: float) -> None:
    """The direction of travel for the ABS speed, which is a magnitude: the last signed speed plus
    the ABS acceleration (signed) over the cycle gives the sign, the ABS speed the magnitude. While
    moving, one cycle's acceleration cannot reverse the sign; through zero it does (a roll-back
    pulled forward); from rest (signed speed 0) the car moves the way it accelerates. A sign left
    wrong at rest carries no speed and is set right by the next departure."""
    dt = t_s - st.direction_t_s if st.direction_t_s is not None else 0.0
    st.direction_t_s = t_s
    v_pred = st.v_signed_m_s + accel_m_s2 * max(dt, 0.0)
    if v_pred != 0.0:
        st.output_sign = 1.0 if v_pred > 0.0 else -1.0
    st.v_signed_m_s = st.output_sign * v_m_s


def substitute_speeds(st: PlausibilityState, inp: TcmInputs, locked_gear: int | None,
                      cal: Calibration) -> dict[str, float]:
    """Replacement values for failed (or lost) speeds, from the redundant sensors:

    - output shaft: an engaged input shaft with a good sensor / its ratio (negative in reverse),
      else the ABS vehicle speed / r, signed by :func:`track_direction` (the ABS acceleration
      carries the sign through zero and from rest);
    - input shaft h: output shaft x the ratio of the gear engaged on h; with no gear engaged,
      the engine speed if h's clutch is locked, else the last substitute (nothing needs a free
      shaft's speed);
    - engine (implausible, or its message lost): the input shaft of the locked clutch;
    - vehicle speed (implausible, or its message lost): output shaft x r.

    A lost HIL_ShaftSpeeds frame counts as all three shaft sensors failed: the output speed then
    comes from the ABS vehicle speed and the engaged input shafts from it.

    Returns only the fields it replaces (names of :class:`TcmInputs`); ``st.engine_known`` and
    ``st.output_known`` say whether the engine and output speeds then in use are measured or
    substituted (an input shaft with a gear engaged follows the output).
    """
    failed = st.failed_set()
    bad = failed if inp.shafts_valid else failed | SHAFT_SENSORS
    sub: dict[str, float] = {}
    w_out = inp.omega_out_rad_s
    st.output_known = "output" not in bad
    if "output" in bad:
        w_new = None
        for h in (1, 2):
            g = inp.sync(h)
            r = input_per_output(g, cal)
            if r is not None and f"input{h}" not in bad and inp.feedback_valid:
                w_new = inp.omega_in(h) / r * (-1.0 if g == REVERSE else 1.0)
                break
        if w_new is None and inp.vehicle_valid and "vehicle" not in bad:
            track_direction(st, inp.v_vehicle_m_s, inp.accel_vehicle_m_s2, inp.t_s)
            w_new = st.output_sign * inp.v_vehicle_m_s / cal.vehicle.output_radius_m_per_rad
        if w_new is not None:
            w_out = w_new
            sub["omega_out_rad_s"] = w_out
            st.output_known = True
    else:                                   # measured: its sign is the direction
        if abs(w_out) > 1.0:
            st.output_sign = 1.0 if w_out > 0 else -1.0
        st.v_signed_m_s = w_out * cal.vehicle.output_radius_m_per_rad
        st.direction_t_s = inp.t_s
    w_e = inp.omega_engine_rad_s
    engine_ok = inp.engine_valid and "engine" not in bad
    for h in (1, 2):
        if f"input{h}" not in bad:
            continue
        r = input_per_output(inp.sync(h), cal) if inp.feedback_valid else None
        if r is not None and st.output_known:
            st.input_sub_rad_s[h - 1] = abs(w_out) * r
        elif locked_gear is not None and shaft_of(locked_gear) == h and engine_ok:
            st.input_sub_rad_s[h - 1] = w_e
        sub[f"omega_in{h}_rad_s"] = st.input_sub_rad_s[h - 1]
    st.engine_known = engine_ok
    if not engine_ok and locked_gear is not None:
        h = shaft_of(locked_gear)
        sub["omega_engine_rad_s"] = sub.get(f"omega_in{h}_rad_s", inp.omega_in(h))
        st.engine_known = True
    if ("vehicle" in bad or not inp.vehicle_valid) and st.output_known:
        sub["v_vehicle_m_s"] = abs(w_out) * cal.vehicle.output_radius_m_per_rad
    return sub


def guard_output_speed_rad_s(st: PlausibilityState, inp: TcmInputs, cal: Calibration) -> float:
    """Output-shaft speed for over-speed guards: the highest of the estimates from every sensor
    not confirmed bad (output shaft, each engaged input shaft, ABS vehicle speed). A sensor stuck
    low can then never make a downshift or a preselection look safe; one stuck high only makes
    the TCM refuse, which is the safe side."""
    bad = st.failed_set()
    est = []
    if inp.shafts_valid:
        if "output" not in bad:
            est.append(abs(inp.omega_out_rad_s))
        if inp.feedback_valid:
            for h in (1, 2):
                r = input_per_output(inp.sync(h), cal)
                if r is not None and f"input{h}" not in bad:
                    est.append(inp.omega_in(h) / r)
    if inp.vehicle_valid and "vehicle" not in bad:
        est.append(inp.v_vehicle_m_s / cal.vehicle.output_radius_m_per_rad)
    return max(est) if est else abs(inp.omega_out_rad_s)


def engine_speed_in_gear_rad_s(omega_out_rad_s: float, gear: int, cal: Calibration) -> float:
    """Engine (= input shaft) speed with ``gear`` engaged and its clutch locked."""
    r = input_per_output(gear, cal)
    return abs(omega_out_rad_s) * (r or 0.0)
