"""Validation of the plant parameter set (plant/params.toml, plant/params.py) against the thesis.

Expected values are computed here from the raw parameters with the thesis equations (3.15,
3.29/3.30, 3.44) or are the thesis's own published figures; nothing is copied from a run.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from plant import kernel as K
from plant.params import (ParamError, derived_figures, final_drive, load_params,
                          mean_clutch_radius_m, overall_ratio, reflected_inertia_kgm2)
from plant.physics import Powertrain, pack_params

try:
    from plant_helpers import (ON_P1, ON_P2, REVERSE, RPM_PER_RAD_S, hand_j_deq,
                               hand_mean_radius_m, hand_overall_ratio)
except ImportError:  # tests/ imported as a package
    from tests.plant_helpers import (ON_P1, ON_P2, REVERSE, RPM_PER_RAD_S, hand_j_deq,
                                     hand_mean_radius_m, hand_overall_ratio)

PS = load_params()
NAMES = PS.names()

# key suffix -> the unit string it stands for; longest suffix wins (``_nm_s_rad`` before ``_rad``)
SUFFIX_UNITS = {
    "_kgm2": "kg m^2",
    "_nm_s_rad": "N m s/rad",
    "_nm_rad": "N m/rad",
    "_nm": "N m",
    "_rpm": "rpm",
    "_s3_m3": "s^3/m^3",
    "_s2_m2": "s^2/m^2",
    "_s_m": "s/m",
    "_n_s": "N/s",
    "_n": "N",
    "_s": "s",
    "_j_k": "J/K",
    "_w_k": "W/K",
    "_k": "K",
    "_c": "degC",
    "_kg_m3": "kg/m^3",
    "_kg": "kg",
    "_m_s2": "m/s^2",
    "_m_s": "m/s",
    "_m2": "m^2",
    "_m": "m",
    "_rad": "rad",
}
# parameters that are dimensionless by nature (ratios, coefficients, counts): unit "-"
DIMENSIONLESS = {
    "clutch.friction_surfaces",
    "clutch.mu_static",
    "clutch.mu_coulomb",
    "gearbox.ratio_gear",
    "gearbox.ratio_reverse",
    "gearbox.final_drive_s1",
    "gearbox.final_drive_s2",
    "vehicle.drag_coefficient",
    "vehicle.rolling_resistance",
}


def _suffix_unit(name: str) -> str | None:
    key = name.split(".", 1)[1]
    for suffix in sorted(SUFFIX_UNITS, key=len, reverse=True):
        if key.endswith(suffix):
            return SUFFIX_UNITS[suffix]
    return None


# ---- units and sources --------------------------------------------------------------------------

def test_parameter_set_is_not_trivial():
    assert len(NAMES) >= 50, NAMES
    assert {n.split(".")[0] for n in NAMES} >= {"engine", "clutch", "gearbox", "driveline", "vehicle", "sim"}
    assert DIMENSIONLESS <= set(NAMES), DIMENSIONLESS - set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_every_parameter_has_unit_and_source(name):
    entry = PS.entries[name]
    assert isinstance(entry.unit, str) and entry.unit.strip(), f"{name}: empty unit"
    assert isinstance(entry.source, str) and entry.source.strip(), f"{name}: empty source"


@pytest.mark.parametrize("name", NAMES)
def test_key_suffix_names_the_unit(name):
    unit = PS.entries[name].unit
    if name in DIMENSIONLESS:
        assert unit == "-", f"{name} is listed dimensionless but its unit is {unit!r}"
        assert _suffix_unit(name) is None, f"{name}: dimensionless key looks like it has a unit suffix"
        return
    expected = _suffix_unit(name)
    assert expected is not None, f"{name} ({unit!r}): dimensional key without a unit suffix"
    assert unit == expected, f"{name}: key suffix says {expected!r}, unit field says {unit!r}"


@pytest.mark.parametrize("name", NAMES)
def test_values_are_finite_numbers(name):
    v = PS[name]
    values = v if isinstance(v, list) else [v]
    assert values, name
    for item in values:
        assert isinstance(item, (int, float)) and not isinstance(item, bool), (name, item)
        assert math.isfinite(item), (name, item)


def test_tables_and_orderings_are_consistent():
    speeds = PS["engine.full_load_speed_rpm"]
    torques = PS["engine.full_load_brake_torque_nm"]
    assert len(speeds) == len(torques)
    assert np.all(np.diff(speeds) > 0)
    assert all(t > 0 for t in torques)
    ratios = PS["gearbox.ratio_gear"]
    assert len(ratios) == 6 and np.all(np.diff(ratios) < 0)
    assert PS["clutch.inner_radius_m"] < PS["clutch.outer_radius_m"]
    assert 0 < PS["clutch.mu_coulomb"] < PS["clutch.mu_static"]
    assert PS["engine.stall_speed_rpm"] < PS["engine.idle_speed_rpm"] < PS["engine.rev_limit_rpm"]
    assert PS["engine.rev_limit_rpm"] <= speeds[-1]


def test_load_params_rejects_an_entry_without_unit():
    with pytest.raises(ParamError):
        load_params('[vehicle]\nmass_kg = { value = 1400.0, source = "x" }\n')
    good = load_params('[vehicle]\nmass_kg = { value = 1400.0, unit = "kg", source = "x" }\n')
    assert good["vehicle.mass_kg"] == 1400.0


# ---- overrides ----------------------------------------------------------------------------------

def test_override_changes_only_the_named_value():
    new = PS.with_overrides({"vehicle.mass_kg": 1500, "clutch.friction_surfaces": "2",
                             "gearbox.ratio_gear": "3.9, 2.4, 1.4, 1.0, 0.85, 0.7"})
    assert new["vehicle.mass_kg"] == 1500.0
    assert new["clutch.friction_surfaces"] == 2 and isinstance(new["clutch.friction_surfaces"], int)
    assert new["gearbox.ratio_gear"] == [3.9, 2.4, 1.4, 1.0, 0.85, 0.7]
    assert PS["vehicle.mass_kg"] == 1400.0, "the original set must stay untouched"
    assert new.entries["vehicle.mass_kg"].unit == PS.entries["vehicle.mass_kg"].unit
    assert "overridden" in new.entries["vehicle.mass_kg"].source
    for name in NAMES:
        if name not in ("vehicle.mass_kg", "clutch.friction_surfaces", "gearbox.ratio_gear"):
            assert new[name] == PS[name], name


def test_override_reaches_the_kernel_parameter_vector():
    new = PS.with_overrides({"vehicle.mass_kg": 1500.0, "gearbox.final_drive_s2": 4.0})
    p, _, _ = pack_params(new)
    assert p[K.P_M] == 1500.0
    assert p[K.P_RATIO + 3] == pytest.approx(PS["gearbox.ratio_gear"][2] * 4.0, rel=1e-12)
    assert p[K.P_RATIO + 1] == pytest.approx(hand_overall_ratio(PS, 1), rel=1e-12)
    assert Powertrain(new).p[K.P_M] == 1500.0


def test_override_of_unknown_name_raises():
    with pytest.raises(ParamError):
        PS.with_overrides({"vehicle.mass": 1500})
    with pytest.raises(ParamError):
        PS.with_overrides({"nosuchsection.mass_kg": 1500})
    with pytest.raises(ParamError):
        _ = PS["vehicle.no_such_key_kg"]


@pytest.mark.parametrize("name, value", [
    ("vehicle.mass_kg", "abc"),
    ("vehicle.mass_kg", ""),
    ("vehicle.mass_kg", "nan"),
    ("vehicle.mass_kg", float("inf")),
    ("vehicle.mass_kg", None),
    ("vehicle.mass_kg", [1.0, 2.0]),
    ("vehicle.mass_kg", {"v": 1.0}),
    ("gearbox.ratio_gear", 5.0),
    ("gearbox.ratio_gear", [1.0, 2.0]),
    ("gearbox.ratio_gear", [1.0, 2.0, 3.0, 4.0, 5.0, float("nan")]),
    ("gearbox.ratio_gear", "a, b, c, d, e, f"),
    ("gearbox.ratio_gear", ["x"] * 6),
])
def test_override_with_non_number_raises_param_error(name, value):
    with pytest.raises(ParamError):
        PS.with_overrides({name: value})


# ---- derived figures against the thesis ---------------------------------------------------------

def test_mean_clutch_radius_eq_3_15():
    ro, ri = PS["clutch.outer_radius_m"], PS["clutch.inner_radius_m"]
    # eq. 3.15 by hand: the friction radius of a uniform-pressure annulus
    rm = (2.0 / 3.0) * (ro ** 3 - ri ** 3) / (ro ** 2 - ri ** 2)
    # independent numeric check, uniform pressure p: T / (mu F) = int(r * p 2 pi r dr) / int(p 2 pi r dr)
    trapezoid = getattr(np, "trapezoid", None) or np.trapz
    r = np.linspace(ri, ro, 200001)
    rm_num = trapezoid(r * r, r) / trapezoid(r, r)
    assert rm == pytest.approx(rm_num, rel=1e-8)
    assert ri < rm < ro
    assert mean_clutch_radius_m(PS) == pytest.approx(rm, rel=1e-12)
    assert hand_mean_radius_m(PS) == pytest.approx(rm, rel=1e-12)
    p, _, _ = pack_params(PS)
    assert p[K.P_RM] == pytest.approx(rm, rel=1e-12)
    assert derived_figures(PS)["mean_clutch_radius_m"] == pytest.approx(rm, abs=1e-6)
    cap = PS["clutch.mu_static"] * rm * PS["clutch.friction_surfaces"]
    assert derived_figures(PS)["clutch_capacity_per_force_nm_n"] == pytest.approx(cap, abs=1e-6)


GEARS = (1, 2, 3, 4, 5, 6, REVERSE)


@pytest.mark.parametrize("gear", GEARS)
def test_overall_ratio_uses_the_final_drive_of_the_gears_output_shaft(gear):
    # S1 carries 1, 2, 5, 6; S2 carries 3, 4, R (thesis section 3.4)
    i_d = PS["gearbox.final_drive_s1"] if gear in (1, 2, 5, 6) else PS["gearbox.final_drive_s2"]
    i_g = -PS["gearbox.ratio_reverse"] if gear == REVERSE else PS["gearbox.ratio_gear"][gear - 1]
    expected = i_g * i_d
    assert overall_ratio(PS, gear) == pytest.approx(expected, rel=1e-12)
    assert final_drive(PS, gear) == i_d
    p, _, _ = pack_params(PS)
    assert p[K.P_RATIO + gear] == pytest.approx(expected, rel=1e-12)
    fig = derived_figures(PS)
    assert fig["overall_ratio"][str(gear)] == pytest.approx(expected, abs=1e-4)
    kmh = 1000.0 / RPM_PER_RAD_S / abs(expected) * PS["vehicle.tyre_radius_m"] * 3.6
    assert fig["kmh_per_1000rpm"][str(gear)] == pytest.approx(kmh, abs=1e-3)


def test_final_drives_differ_so_the_shaft_assignment_matters():
    # otherwise the previous test could not tell S1 from S2
    assert abs(PS["gearbox.final_drive_s1"] - PS["gearbox.final_drive_s2"]) > 0.1


def test_gears_sit_on_their_primary_shafts():
    for g in ON_P1:
        Powertrain(gear_p1=g, gear_p2=2)
    for g in ON_P2:
        Powertrain(gear_p1=1, gear_p2=g)
    for bad in ((2, 2), (1, 3), (4, 6), (1, 1)):
        with pytest.raises(ValueError):
            Powertrain(gear_p1=bad[0], gear_p2=bad[1])


@pytest.mark.parametrize("gear_p1, gear_p2, thesis_kgm2", [
    (1, 2, 3.0299),   # 1st engaged, 2nd preselected
    (5, 6, 0.4119),   # 6th engaged, 5th preselected
])
def test_reflected_inertia_reproduces_thesis_figures(gear_p1, gear_p2, thesis_kgm2):
    # eq. 3.44 written out from the raw parameters
    i_d1, i_d2 = PS["gearbox.final_drive_s1"], PS["gearbox.final_drive_s2"]
    r1 = PS["gearbox.ratio_gear"][gear_p1 - 1] * (i_d1 if gear_p1 in (1, 2, 5, 6) else i_d2)
    r2 = PS["gearbox.ratio_gear"][gear_p2 - 1] * (i_d1 if gear_p2 in (1, 2, 5, 6) else i_d2)
    j_hand = (PS["gearbox.diff_inertia_kgm2"] + PS["gearbox.s1_inertia_kgm2"] * i_d1 ** 2
              + PS["gearbox.s2_inertia_kgm2"] * i_d2 ** 2
              + PS["gearbox.p1_inertia_kgm2"] * r1 ** 2 + PS["gearbox.p2_inertia_kgm2"] * r2 ** 2)
    assert j_hand == pytest.approx(thesis_kgm2, rel=0.01), f"eq. 3.44 by hand gives {j_hand:.4f}"
    j_plant = reflected_inertia_kgm2(PS, gear_p1, gear_p2)
    assert j_plant == pytest.approx(thesis_kgm2, rel=0.01), f"plant gives {j_plant:.4f}"
    assert j_plant == pytest.approx(j_hand, rel=1e-12)
    engaged, presel = (gear_p1, gear_p2) if thesis_kgm2 > 1 else (gear_p2, gear_p1)
    assert derived_figures(PS)["reflected_inertia_kgm2"][f"{engaged}/{presel}"] == pytest.approx(j_hand, abs=1e-5)


@pytest.mark.parametrize("gear_p1", (0, 1, 3, 5))
@pytest.mark.parametrize("gear_p2", (0, 2, 4, 6, REVERSE))
def test_kernel_differential_inertia_is_eq_3_44(gear_p1, gear_p2):
    # the kernel builds J_Deq as P_JFIX + J_P1 r1^2 + J_P2 r2^2 (advance(), "primary shafts,
    # differential"): check that against the hand formula for every gear pair
    p, _, _ = pack_params(PS)
    j = p[K.P_JFIX]
    if gear_p1:
        j += p[K.P_JP1] * p[K.P_RATIO + gear_p1] ** 2
    if gear_p2:
        j += p[K.P_JP2] * p[K.P_RATIO + gear_p2] ** 2
    assert j == pytest.approx(hand_j_deq(PS, gear_p1, gear_p2), rel=1e-12)
    assert reflected_inertia_kgm2(PS, gear_p1, gear_p2) == pytest.approx(j, rel=1e-12)


def test_wheel_inertia_includes_vehicle_mass_eq_3_53_3_54():
    p, _, _ = pack_params(PS)
    r = PS["vehicle.tyre_radius_m"]
    m_v = PS["vehicle.mass_kg"] + PS["driveline.non_driven_inertia_kgm2"] / r ** 2   # eq. 3.54
    assert p[K.P_MEFF] == pytest.approx(PS["driveline.wheel_inertia_kgm2"] + m_v * r ** 2, rel=1e-12)
    cda = PS["vehicle.drag_coefficient"] * PS["vehicle.frontal_area_m2"] * PS["vehicle.air_density_kg_m3"]
    assert p[K.P_CDA] == pytest.approx(cda, rel=1e-12)


def test_engine_map_in_kernel_is_brake_torque_plus_losses():
    p, w_tab, t_tab = pack_params(PS)
    w = np.asarray(PS["engine.full_load_speed_rpm"], float) * 2 * math.pi / 60
    assert np.allclose(w_tab, w, rtol=1e-12)
    assert np.allclose(t_tab - PS["engine.loss_coeff_nm_s_rad"] * w, PS["engine.full_load_brake_torque_nm"],
                       rtol=1e-12)


@pytest.mark.parametrize("name, value", [
    ("vehicle.mass_kg", 0.0), ("engine.inertia_kgm2", -0.1), ("vehicle.tyre_radius_m", 0.0),
    ("clutch.inner_radius_m", 0.2), ("sim.step_s", 0.01), ("clutch.mu_coulomb", 0.9),
])
def test_physically_meaningless_overrides_are_refused_up_front(name, value):
    with pytest.raises(ParamError):
        PS.with_overrides({name: value})
