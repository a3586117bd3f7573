"""ASAM MDF 4 export: a run's trace and a decoded CAN log, read back with asammdf."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

asammdf = pytest.importorskip("asammdf")
from asammdf import MDF  # noqa: E402

from dbc import VIRTUAL_TIME_MESSAGES, load_database  # noqa: E402
from hil.cli import main  # noqa: E402
from hil.logs.decode import decode_log  # noqa: E402
from hil.logs.mdf import decoded_log_to_mdf, read_trace_csv, unit_for, write_mdf  # noqa: E402
from hil.rig.runner import TRACE_COLUMNS, run_lockstep, write_can_log, write_trace_csv  # noqa: E402
from hil.rig.scenario import parse_scenario  # noqa: E402

SHORT = 'name = "short"\nduration_s = 6.0\napp_pct = [[0.0, 0.0], [0.5, 60.0]]\n'
DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A short closed-loop run written as `dct-hil run` writes it."""
    d = tmp_path_factory.mktemp("run")
    result = run_lockstep(parse_scenario(SHORT, "short.toml"))
    write_trace_csv(result.trace, d / "trace.csv")
    write_can_log(result.log, d / "can.log")
    return d, result.trace


def _channels(mdf: MDF, group: int) -> dict[str, object]:
    return {ch.name: mdf.get(ch.name, group=group, index=i) for i, ch in enumerate(mdf.groups[group].channels)
            if i != 0}


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def test_units_from_column_names():
    assert {c: unit_for(c) for c in ("t_s", "engine_rpm", "v_kmh", "force_c1_n", "torque_c1_min_nm",
                                      "accel_m_s2", "clutch_temp_est_c2_c", "app_pct", "grade_rad",
                                      "friction_energy_c1_j", "distance_m", "gear", "locked_c1", "sync_p2")} == {
        "t_s": "s", "engine_rpm": "rpm", "v_kmh": "km/h", "force_c1_n": "N", "torque_c1_min_nm": "Nm",
        "accel_m_s2": "m/s^2", "clutch_temp_est_c2_c": "degC", "app_pct": "%", "grade_rad": "rad",
        "friction_energy_c1_j": "J", "distance_m": "m", "gear": "", "locked_c1": "", "sync_p2": ""}


def test_trace_round_trip(run_dir, tmp_path):
    d, trace = run_dir
    out = write_mdf(trace, tmp_path / "trace.mf4", comment="short run")
    from_csv = _read_csv(d / "trace.csv")
    assert list(from_csv) == list(TRACE_COLUMNS)
    n = len(trace["t_s"])
    with MDF(out) as mdf:
        assert mdf.version.startswith("4.")
        assert "short run" in mdf.header.comment
        assert len(mdf.groups) == 1
        chans = _channels(mdf, 0)
        assert list(chans) == [c for c in TRACE_COLUMNS if c != "t_s"]         # every column, in order
        for name, sig in chans.items():
            assert len(sig.samples) == n, name
            np.testing.assert_array_equal(sig.timestamps, trace["t_s"])      # the master is t_s
            # exact against the run's own arrays (float64 stored), %.6g against the CSV
            np.testing.assert_array_equal(sig.samples, trace[name], err_msg=name)
            np.testing.assert_allclose(sig.samples.astype(float), from_csv[name], rtol=1e-5, atol=1e-12,
                                       err_msg=name)
            assert sig.unit == unit_for(name), name
            if unit_for(name) == "":
                assert sig.samples.dtype.kind in "iu", name                 # gear, flags: integers
            else:
                assert sig.samples.dtype == np.float64, name
        assert chans["engine_rpm"].unit == "rpm" and chans["v_kmh"].unit == "km/h"
        assert chans["clutch_temp_c1_c"].unit == "degC" and chans["accel_m_s2"].unit == "m/s^2"
        assert mdf.groups[0].channels[0].unit == "s"


def test_cli_run_dir_from_csv(run_dir, tmp_path, capsys):
    d, trace = run_dir
    out = tmp_path / "run.mf4"
    assert main(["mdf", str(d), "--with-log", "-o", str(out)]) == 0
    assert f"{len(TRACE_COLUMNS)} columns" in capsys.readouterr().err
    from_csv = read_trace_csv(d / "trace.csv")
    db = load_database()
    with MDF(out) as mdf:
        names = [g.channel_group.acq_name for g in mdf.groups]
        assert names[0] == "trace" and set(names[1:]) == {m.name for m in db.messages} - set(VIRTUAL_TIME_MESSAGES)
        chans = _channels(mdf, 0)
        for name, sig in chans.items():                          # the CSV's values exactly
            np.testing.assert_array_equal(sig.samples, from_csv[name], err_msg=name)
            assert sig.unit == unit_for(name)
        np.testing.assert_allclose(chans["engine_rpm"].samples, trace["engine_rpm"], rtol=1e-5)
        assert mdf.get("EngineSpeed").unit == "rpm"


def test_decoded_log_channels_are_dbc_signals(run_dir, tmp_path):
    d, _ = run_dir
    out = tmp_path / "can.mf4"
    info = decoded_log_to_mdf(d / "can.log", out)
    db = load_database()
    table = decode_log(d / "can.log")
    res = table.result
    on_bus = [m for m in db.messages if m.name not in VIRTUAL_TIME_MESSAGES]     # a lockstep drive's log
    expect = {m.name: [s for s in m.signals if not s.name.endswith(("_CRC", "_Counter"))] for m in on_bus}
    assert info["messages"] == [m.name for m in on_bus]
    assert info["channels"] == sum(len(v) for v in expect.values())
    with MDF(out) as mdf:
        assert len(mdf.groups) == len(on_bus)
        for gi, grp in enumerate(mdf.groups):
            msg = grp.channel_group.acq_name
            dm = res.messages[msg]
            chans = _channels(mdf, gi)
            assert list(chans) == [s.name for s in expect[msg]]             # DBC names, DBC order
            for s in expect[msg]:
                sig = chans[s.name]
                assert sig.unit == (s.unit or ""), (msg, s.name)
                np.testing.assert_allclose(sig.timestamps, dm.t - res.frames.t0, rtol=0, atol=1e-12)
                raw = mdf.get(s.name, group=gi, raw=True).samples
                np.testing.assert_array_equal(raw.astype(np.int64), dm.raw[s.name])
                if s.choices:
                    texts = [str(s.choices.get(int(v), "")) for v in dm.raw[s.name]]
                    assert [b.decode() for b in sig.samples] == texts
                else:
                    np.testing.assert_allclose(sig.samples, dm.phys[s.name], rtol=1e-12, atol=1e-12)
        units = {ch.name: ch.unit for g in mdf.groups for ch in g.channels[1:]}
        assert units["EngineSpeed"] == "rpm" and units["VehicleSpeed"] == "km/h"
        assert units["ClutchForceC1Actual"] == "N" and units["ClutchTempEstC1"] == "degC"
        assert units["VehicleAccelLong"] == "m/s^2" and units["CurrentGear"] == ""


def test_corrupt_log_skips_bad_frames(tmp_path):
    out = tmp_path / "c.mf4"
    info = decoded_log_to_mdf(DATA / "short_head_corrupt.log", out, signals=["EngineSpeed", "CurrentGear"])
    assert info["messages"] == ["ECM_EngineData", "TCM_Status"]
    assert any("bad CRC" in line for line in info["report"])
    clean = decode_log(DATA / "short_head_corrupt.log", ["EngineSpeed"]).result.messages["ECM_EngineData"]
    with MDF(out) as mdf:
        assert [ch.name for g in mdf.groups for ch in g.channels[1:]] == ["EngineSpeed", "CurrentGear"]
        np.testing.assert_array_equal(mdf.get("EngineSpeed").samples, clean.phys["EngineSpeed"])


def test_cli_errors(tmp_path, capsys):
    assert main(["mdf", str(tmp_path / "nothing"), "-o", str(tmp_path / "x.mf4")]) == 2
    assert "no such file or directory" in capsys.readouterr().err
    assert main(["mdf", str(tmp_path), "-o", str(tmp_path / "x.mf4")]) == 2
    assert "no trace.csv" in capsys.readouterr().err
    assert main(["mdf", str(DATA / "short_head.log"), "--signals", "EngineSped", "-o", str(tmp_path / "x.mf4")]) == 2
    assert "did you mean EngineSpeed" in capsys.readouterr().err
    assert not (tmp_path / "x.mf4").exists()
