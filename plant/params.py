"""The plant parameter set: one TOML file of SI values, each with its unit and source.

`load_params()` reads the shipped set; `ParamSet.with_overrides({"vehicle.mass_kg": 1500})`
changes values by dotted name; `derived_figures()` gives the numbers an engineer checks first
(mean clutch radius, overall ratios, reflected inertia at the differential per gear pair).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Mapping

#: gear codes on the bus: 0 neutral, 1..6 forward gears, 7 reverse
NEUTRAL = 0
REVERSE = 7
P1_GEARS = (1, 3, 5)            # solid shaft P1 behind C1
P2_GEARS = (2, 4, 6, REVERSE)   # hollow shaft P2 behind C2
S1_GEARS = (1, 2, 5, 6)         # output shaft S1 (final drive i_D1)
S2_GEARS = (3, 4, REVERSE)      # output shaft S2 (final drive i_D2)


class ParamError(ValueError):
    """A parameter name or value that the set does not accept."""


@dataclass(frozen=True)
class Param:
    value: Any
    unit: str
    source: str


@dataclass(frozen=True)
class ParamSet:
    """Flat, immutable view of the parameter file: ``"section.key" -> Param``."""

    entries: Mapping[str, Param] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Any:
        try:
            return self.entries[name].value
        except KeyError:
            raise ParamError(f"unknown plant parameter {name!r}") from None

    def names(self) -> list[str]:
        return sorted(self.entries)

    def with_overrides(self, overrides: Mapping[str, Any], *, check: bool = True) -> "ParamSet":
        """A copy with values replaced by dotted name; ``check`` also refuses physically
        meaningless sets (see ``validate``), ``check=False`` only names and numbers."""
        new = dict(self.entries)
        for name, value in overrides.items():
            if name not in new:
                raise ParamError(f"unknown plant parameter {name!r}; see `dct-hil params`")
            old = new[name]
            new[name] = Param(_coerce(name, old.value, value), old.unit, old.source + " (overridden)")
        return validate(ParamSet(new)) if check else ParamSet(new)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        return {k: {"value": p.value, "unit": p.unit, "source": p.source} for k, p in sorted(self.entries.items())}


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ParamError(f"{name}: {value!r} is not a number")
    try:
        v = float(value.strip() if isinstance(value, str) else value)
    except ValueError:
        raise ParamError(f"{name}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise ParamError(f"{name}: value must be finite")
    return v


def _coerce(name: str, old: Any, value: Any) -> Any:
    if isinstance(old, list):
        if isinstance(value, str):
            value = [v for v in value.strip().strip("[]").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)) or len(value) != len(old):
            raise ParamError(f"{name}: expected a list of {len(old)} numbers")
        return [_number(name, v) for v in value]
    v = _number(name, value)
    return type(old)(v) if isinstance(old, int) and v.is_integer() else v


#: parameters that must be strictly positive for the equations to mean anything (inertias, masses,
#: radii, stiffnesses, time constants, the step); the rest may be zero (drags, offsets, slopes)
POSITIVE = (
    "engine.inertia_kgm2", "engine.idle_speed_rpm", "engine.torque_lag_s", "engine.intervention_lag_s",
    "engine.rev_limit_rpm", "engine.rev_limit_band_rpm",
    "clutch.outer_radius_m", "clutch.inner_radius_m", "clutch.friction_surfaces", "clutch.mu_static",
    "clutch.mu_coulomb", "clutch.output_inertia_kgm2", "clutch.spring_stiffness_nm_rad",
    "clutch.actuator_rise_rate_n_s", "clutch.actuator_fall_rate_n_s", "clutch.actuator_force_max_n",
    "clutch.heat_capacity_j_k", "gearbox.final_drive_s1", "gearbox.final_drive_s2", "gearbox.ratio_reverse",
    "gearbox.p1_inertia_kgm2", "gearbox.p2_inertia_kgm2", "gearbox.sync_torque_nm", "gearbox.sync_time_min_s",
    "gearbox.sync_force_max_n",
    "driveline.halfshaft_stiffness_nm_rad", "driveline.wheel_inertia_kgm2", "vehicle.mass_kg",
    "vehicle.tyre_radius_m", "vehicle.gravity_m_s2", "vehicle.rolling_fade_speed_m_s", "sim.step_s",
)


def validate(p: ParamSet) -> ParamSet:
    """Raise ParamError for a set the plant cannot run: before a run, not a ZeroDivisionError in it."""
    have = p.entries
    for name in POSITIVE:
        if name in have and not p[name] > 0:
            raise ParamError(f"{name} = {p[name]} must be > 0 [{p.entries[name].unit}]")
    if "gearbox.ratio_gear" in have and not all(r > 0 for r in p["gearbox.ratio_gear"]):
        raise ParamError("gearbox.ratio_gear: every ratio must be > 0")
    if {"clutch.inner_radius_m", "clutch.outer_radius_m"} <= have.keys() and \
            p["clutch.inner_radius_m"] >= p["clutch.outer_radius_m"]:
        raise ParamError("clutch.inner_radius_m must be smaller than clutch.outer_radius_m")
    if {"clutch.mu_coulomb", "clutch.mu_static"} <= have.keys() and p["clutch.mu_coulomb"] > p["clutch.mu_static"]:
        raise ParamError("clutch.mu_coulomb must not exceed clutch.mu_static")
    if "engine.full_load_speed_rpm" in have:
        speeds = p["engine.full_load_speed_rpm"]
        if any(b <= a for a, b in zip(speeds, speeds[1:])):
            raise ParamError("engine.full_load_speed_rpm must be strictly increasing")
        if len(p["engine.full_load_brake_torque_nm"]) != len(speeds):
            raise ParamError("engine.full_load_brake_torque_nm needs one value per speed breakpoint")
    if "sim.step_s" in have and p["sim.step_s"] > 1e-3:
        raise ParamError("sim.step_s above 1 ms cannot resolve the driven-plate mode (~55 Hz) stably")
    return p


def load_params(text: str | None = None) -> ParamSet:
    """Load the shipped parameter set (or one given as TOML text)."""
    if text is None:
        text = resources.files("plant").joinpath("params.toml").read_text(encoding="utf-8")
    raw = tomllib.loads(text)
    entries: dict[str, Param] = {}
    for section, table in raw.items():
        for key, spec in table.items():
            if not isinstance(spec, dict) or {"value", "unit", "source"} - spec.keys():
                raise ParamError(f"{section}.{key}: needs value, unit and source")
            entries[f"{section}.{key}"] = Param(spec["value"], spec["unit"], spec["source"])
    return validate(ParamSet(entries))


# ---------------------------------------------------------------------------------------------
# derived figures


def mean_clutch_radius_m(p: ParamSet) -> float:
    """R_m of eq. 3.15."""
    ro, ri = p["clutch.outer_radius_m"], p["clutch.inner_radius_m"]
    return 2.0 * (ro**3 - ri**3) / (3.0 * (ro**2 - ri**2))


def gear_ratio(p: ParamSet, gear: int) -> float:
    """Gear ratio of a gear code (sign included: reverse turns the output backwards)."""
    if gear == REVERSE:
        return -p["gearbox.ratio_reverse"]
    if 1 <= gear <= 6:
        return p["gearbox.ratio_gear"][gear - 1]
    raise ParamError(f"no ratio for gear code {gear}")


def final_drive(p: ParamSet, gear: int) -> float:
    """Final drive of the output shaft that carries this gear (S1: 1, 2, 5, 6; S2: 3, 4, R)."""
    return p["gearbox.final_drive_s1"] if gear in S1_GEARS else p["gearbox.final_drive_s2"]


def overall_ratio(p: ParamSet, gear: int) -> float:
    """Primary shaft speed / differential speed with this gear selected."""
    return gear_ratio(p, gear) * final_drive(p, gear)


def reflected_inertia_kgm2(p: ParamSet, gear_p1: int, gear_p2: int) -> float:
    """J_Deq of eq. 3.44 with gear_p1 selected on P1 and gear_p2 on P2 (0 = neutral)."""
    id1, id2 = p["gearbox.final_drive_s1"], p["gearbox.final_drive_s2"]
    j = p["gearbox.diff_inertia_kgm2"] + p["gearbox.s1_inertia_kgm2"] * id1**2 + p["gearbox.s2_inertia_kgm2"] * id2**2
    if gear_p1:
        j += p["gearbox.p1_inertia_kgm2"] * overall_ratio(p, gear_p1) ** 2
    if gear_p2:
        j += p["gearbox.p2_inertia_kgm2"] * overall_ratio(p, gear_p2) ** 2
    return j


def shaft_of(gear: int) -> int:
    """1 if the gear sits on primary shaft P1, 2 for P2."""
    if gear in P1_GEARS:
        return 1
    if gear in P2_GEARS:
        return 2
    raise ParamError(f"gear code {gear} is on no primary shaft")


def derived_figures(p: ParamSet) -> dict[str, Any]:
    rm = mean_clutch_radius_m(p)
    pairs = {}
    for engaged in (1, 2, 3, 4, 5, 6):
        for presel in (engaged - 1, engaged + 1):
            if 1 <= presel <= 6:
                g1, g2 = (engaged, presel) if shaft_of(engaged) == 1 else (presel, engaged)
                pairs[f"{engaged}/{presel}"] = round(reflected_inertia_kgm2(p, g1, g2), 5)
    pairs["R/1"] = round(reflected_inertia_kgm2(p, 1, REVERSE), 5)
    r = p["vehicle.tyre_radius_m"]
    return {
        "mean_clutch_radius_m": round(rm, 6),
        "clutch_capacity_per_force_nm_n": round(p["clutch.mu_static"] * rm * p["clutch.friction_surfaces"], 6),
        "clutch_capacity_at_max_force_nm": round(
            p["clutch.mu_static"] * rm * p["clutch.friction_surfaces"] * p["clutch.actuator_force_max_n"], 1),
        "overall_ratio": {str(g): round(overall_ratio(p, g), 4) for g in (1, 2, 3, 4, 5, 6, REVERSE)},
        "kmh_per_1000rpm": {
            str(g): round(1000 * 2 * math.pi / 60 / abs(overall_ratio(p, g)) * r * 3.6, 3) for g in (1, 2, 3, 4, 5, 6, REVERSE)
        },
        "reflected_inertia_kgm2": pairs,
        "vehicle_equivalent_mass_kg": round(
            p["vehicle.mass_kg"] + (p["driveline.non_driven_inertia_kgm2"] + p["driveline.wheel_inertia_kgm2"]) / r**2, 2),
    }
