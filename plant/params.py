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

    def with_overrides(self, overrides: Mapping[str, Any]) -> "ParamSet":
        new = dict(self.entries)
        for name, value in overrides.items():
            if name not in new:
                raise ParamError(f"unknown plant parameter {name!r}; see `dct-hil params`")
            old = new[name]
            new[name] = Param(_coerce(name, old.value, value), old.unit, old.source + " (overridden)")
        return ParamSet(new)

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
    return ParamSet(entries)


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
