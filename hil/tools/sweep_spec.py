"""What a ``dct-hil sweep`` runs: the parameter grid or random samples (:class:`SweepSpec`), parsed
and checked against the plant parameters and TCM calibration before anything starts, expanded into
cases (:func:`build_cases`), and the per-run metrics (:data:`METRICS`) with the limits a run is
judged by."""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Sequence

#: per-run metrics, in column order (None where not measured)
METRICS: dict[str, str] = {
    "n_shifts": "completed shifts",
    "n_incomplete_shifts": "shifts whose on-coming clutch never locked (the TCM's given-up ones included)",
    "max_shift_duration_s": "longest completed shift (decision to on-coming lock)",
    "max_jerk_m_s3": "largest |jerk| over all shifts",
    "max_jerk_lp_m_s3": "largest |jerk| over all shifts, of the acceleration low-passed at 10 Hz (hil.testing.metrics: stable)",
    "min_accel_m_s2": "lowest vehicle acceleration over all shifts",
    "total_friction_energy_j": "clutch friction energy summed over all shifts",
    "max_friction_energy_j": "largest clutch friction energy of one shift",
    "shift_1_2_duration_s": "duration of the first 1-2 shift",
    "negative_offgoing_torque_shifts": "shifts with negative off-going clutch torque",
    "launch_duration_s": "launch: launch phase to clutch lock",
    "launch_friction_energy_j": "launch: friction energy of the launch clutch to its lock",
    "max_launch_lock_jerk_m_s3": "largest |jerk| around the lock-up over all launches",
    "max_preselection_jerk_m_s3": "largest |jerk| of a synchronizer change (preselection), within a shift or not",
    "time_0_100_kmh_s": "pedal to 100 km/h",
    "v_max_kmh": "highest vehicle speed",
    "engine_rpm_min": "lowest engine speed",
    "clutch_temp_max_c": "hottest plant clutch temperature",
    "stalled": "the engine stalled",
    "energy_balance_error": "relative energy balance error of the plant",
    "frame_errors": "CAN frames of the DBC's messages rejected by the receivers (unknown ids not counted)",
    "friction_ratio_c1": "our TCM's learned C1 friction at the end: k-factor over the calibrated one (tcm.adaptation)",
    "friction_ratio_c2": "our TCM's learned C2 friction at the end: k-factor over the calibrated one (tcm.adaptation)",
}



class SweepError(ValueError):
    """A sweep specification that cannot be run (exit 2)."""


@dataclass(frozen=True)
class Case:
    run_id: int
    #: dotted key (``plant.vehicle.mass_kg``) -> value as given (the string ``--set`` would take)
    params: dict[str, str]


@dataclass
class SweepSpec:
    grid: dict[str, list[str]] = field(default_factory=dict)
    random: dict[str, tuple[float, float]] = field(default_factory=dict)
    samples: int = 0
    seed: int = 0

    @property
    def keys(self) -> list[str]:
        return list(self.grid) + list(self.random)


def split_values(text: str) -> list[str]:
    """``1,2,3`` -> ["1", "2", "3"]; commas inside brackets stay (``[1,2],[3,4]``)."""
    out, depth, cur = [], 0, []
    for ch in text:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return out


def _key_value(item: str, flag: str, example: str) -> tuple[str, str]:
    key, sep, value = item.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key or not value:
        raise SweepError(f"{flag} {item!r}: expected {example}")
    return key, value


def parse_grid(items: Sequence[str]) -> dict[str, list[str]]:
    grid: dict[str, list[str]] = {}
    for item in items:
        key, value = _key_value(item, "--grid", "KEY=V1,V2,..., e.g. tcm.shift.torque_phase_s=0.1,0.15,0.2")
        values = split_values(value)
        if any(not v for v in values):
            raise SweepError(f"--grid {item!r}: empty value")
        if key in grid:
            raise SweepError(f"--grid {key}: given twice")
        if len(set(values)) != len(values):
            raise SweepError(f"--grid {key}: a value is repeated")
        grid[key] = values
    return grid


def parse_random(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        key, value = _key_value(item, "--random", "KEY=LO:HI, e.g. plant.vehicle.mass_kg=1200:1700")
        lo_s, sep, hi_s = value.partition(":")
        try:
            lo, hi = float(lo_s), float(hi_s)
        except ValueError:
            lo = hi = math.nan
        if not sep or not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
            raise SweepError(f"--random {item!r}: expected KEY=LO:HI with numbers LO <= HI")
        if key in out:
            raise SweepError(f"--random {key}: given twice")
        out[key] = (lo, hi)
    return out


def parse_limits(items: Sequence[str]) -> dict[str, float]:
    """``max_shift_duration_s=0.8,max_jerk_m_s3=60`` (repeatable) -> {metric: upper limit}."""
    limits: dict[str, float] = {}
    for item in items:
        for part in split_values(item):
            if not part:
                continue
            name, value = _key_value(part, "--limits", "METRIC=MAX, e.g. max_shift_duration_s=0.8")
            if name not in METRICS:
                raise SweepError(f"--limits {name!r}: no such metric; metrics are {', '.join(METRICS)}")
            try:
                v = float(value)
            except ValueError:
                raise SweepError(f"--limits {part!r}: {value!r} is not a number") from None
            if math.isnan(v):
                raise SweepError(f"--limits {part!r}: not a number")
            limits[name] = v
    return limits


def split_key(key: str) -> tuple[str, str]:
    room, _, name = key.partition(".")
    if room not in ("plant", "tcm") or not name:
        raise SweepError(f"{key!r}: names start with plant. or tcm. (see `dct-hil params`)")
    return room, name


def validate_keys(spec: SweepSpec) -> None:
    """Every key known and every grid value accepted, before anything runs (SweepError, or the
    ParamError / CalibrationError of the value, naming it)."""
    import difflib

    from plant.params import load_params
    from tcm.calibration import load_calibration
    params = load_params()
    cal = load_calibration()
    dup = set(spec.grid) & set(spec.random)
    if dup:
        raise SweepError(f"{', '.join(sorted(dup))}: both in --grid and --random")
    for key in spec.keys:
        room, name = split_key(key)
        known = params.names() if room == "plant" else list(cal.flat)
        if name not in known:
            close = difflib.get_close_matches(name, known, n=3, cutoff=0.8)
            hint = f" (did you mean {', '.join(f'{room}.{c}' for c in close)}?)" if close else ""
            raise SweepError(f"unknown {'plant parameter' if room == 'plant' else 'TCM calibration'} "
                             f"{key!r}{hint}; see `dct-hil params`")
        values = spec.grid.get(key) or [repr(v) for v in spec.random[key]]
        for v in values:        # the same coercion the run will do: a bad value fails here
            if room == "plant":
                params.with_overrides({name: v}, check=False)   # meaningless values fail their own row
            else:
                load_calibration({name: v})


def build_cases(spec: SweepSpec) -> list[Case]:
    """Every grid combination (last key fastest) x every random sample."""
    import numpy as np
    if spec.random and spec.samples < 1:
        raise SweepError("--random needs --samples N (N >= 1)")
    if spec.samples and not spec.random:
        raise SweepError("--samples needs at least one --random KEY=LO:HI")
    grid_keys = list(spec.grid)
    combos = list(itertools.product(*(spec.grid[k] for k in grid_keys))) if grid_keys else [()]
    samples: list[dict[str, str]] = [{}]
    if spec.random:
        rng = np.random.default_rng(spec.seed)
        draws = {k: rng.uniform(lo, hi, spec.samples) for k, (lo, hi) in spec.random.items()}
        samples = [{k: repr(float(draws[k][i])) for k in spec.random} for i in range(spec.samples)]
    cases = []
    for combo in combos:
        for sample in samples:
            cases.append(Case(len(cases), {**dict(zip(grid_keys, combo)), **sample}))
    if not spec.keys:
        raise SweepError("nothing to sweep: give --grid KEY=V1,V2,... or --random KEY=LO:HI --samples N")
    return cases
