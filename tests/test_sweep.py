"""dct-hil sweep: parameter sweeps on Dask, with a real scheduler and workers on loopback.

The cluster tests start `dask scheduler` and `dask worker` as separate processes bound to
127.0.0.1 (killed at the end of each test), kill one worker with SIGKILL mid-sweep and check that
its runs are redone and every row equals a direct lockstep run of the same parameters.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from hil.tools import sweep as S  # noqa: E402
from hil.tools import sweep_spec  # noqa: E402
import hil.cli.sweep as sweep_cli  # noqa: E402  (the command starts the cluster)
from hil.cli import main  # noqa: E402
from hil.testing.metrics import summarize  # noqa: E402
from hil.rig.runner import run_lockstep  # noqa: E402
from hil.rig.scenario import parse_scenario  # noqa: E402
from plant.params import load_params  # noqa: E402
from tcm.calibration import load_calibration  # noqa: E402

SHORT = """
name = "short"
description = "launch and 1-2, 2-3 at 60 % pedal, 8 s"
duration_s = 8.0
app_pct = [[0.0, 0.0], [0.5, 60.0]]
"""
NON_DETERMINISTIC = {"worker", "wall_s"}
START_TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def scenario():
    return parse_scenario(SHORT, "short.toml")


@pytest.fixture
def scenario_file(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT, encoding="utf-8")
    return p


def _direct_row(scenario, params: dict[str, str]) -> dict:
    """The metrics of a run in this process, with the same overrides (no Dask)."""
    plant = {k[len("plant."):]: v for k, v in params.items() if k.startswith("plant.")}
    tcm = {k[len("tcm."):]: v for k, v in params.items() if k.startswith("tcm.")}
    result = run_lockstep(scenario, load_params().with_overrides(plant), load_calibration(tcm))
    return S.run_metrics(result), summarize(result.trace)


# --------------------------------------------------------------------------
# a scheduler and workers as separate processes on 127.0.0.1
# --------------------------------------------------------------------------

class ExternalCluster:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self.address: str | None = None
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}

    def _spawn(self, args: list[str], log: str) -> subprocess.Popen:
        f = open(self.tmp / log, "w")
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, env=self.env, cwd=self.tmp)
        f.close()
        self.procs.append(p)
        return p

    def start_scheduler(self) -> str:
        sf = self.tmp / "scheduler.json"
        self._spawn(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--dashboard-address", "127.0.0.1:0",
                     "--scheduler-file", str(sf)], "scheduler.log")
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if sf.is_file():
                try:
                    self.address = json.loads(sf.read_text())["address"]
                    break
                except (ValueError, KeyError):
                    pass
            if self.procs[0].poll() is not None:
                break
            time.sleep(0.1)
        assert self.address, "scheduler did not start: " + (self.tmp / "scheduler.log").read_text()
        assert self.address.startswith("tcp://127.0.0.1:")
        return self.address

    def start_worker(self, name: str) -> subprocess.Popen:
        w = self._spawn(["worker", self.address, "--name", name, "--nthreads", "1", "--nworkers", "1",
                         "--no-nanny", "--no-dashboard", "--dashboard-address", "127.0.0.1:0", "--host", "127.0.0.1",
                         "--death-timeout", "30",
                         "--local-directory", str(self.tmp / f"dask-{name}")], f"{name}.log")
        self.workers.append(w)
        return w

    def listening(self) -> set[str]:
        """Addresses the scheduler and workers listen on."""
        import psutil
        out = set()
        for p in self.procs:
            if p.poll() is None:
                out |= {c.laddr.ip for c in psutil.Process(p.pid).net_connections("tcp") if c.status == "LISTEN"}
        return out

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        deadline = time.monotonic() + 10
        for p in self.procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)


@pytest.fixture
def cluster(tmp_path, request):
    c = ExternalCluster(tmp_path)
    request.addfinalizer(c.stop)
    return c


def test_killed_worker_loses_no_results(cluster, scenario, tmp_path):
    from distributed import Client
    address = cluster.start_scheduler()
    cluster.start_worker("w0")
    cluster.start_worker("w1")
    client = Client(address, timeout=30)
    try:
        client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        assert cluster.listening() == {"127.0.0.1"}    # loopback only, HTTP endpoints included
        pids = client.run(os.getpid)                  # worker address -> pid
        by_pid = {w.pid: w for w in cluster.workers}
        assert set(pids.values()) == set(by_pid)
        spec = S.SweepSpec(grid={"tcm.shift.torque_phase_s": ["0.1", "0.15", "0.2", "0.25"],
                                 "plant.vehicle.mass_kg": ["1300", "1500"]})
        S.validate_keys(spec)
        cases = S.build_cases(spec)
        killed: dict = {}

        def on_result(row, done, total):
            if killed:
                return
            processing = client.processing()
            # a worker busy with a run (the other one first: its run is certainly unfinished)
            busy = sorted((a for a, keys in processing.items() if keys), key=lambda a: a == row["worker"])
            assert busy, f"no worker busy after the first result: {processing}"
            victim = busy[0]
            killed.update(address=victim, keys=list(processing[victim]), after=done)
            os.kill(pids[victim], signal.SIGKILL)

        journal = tmp_path / "journal.csv"
        rows = S.run_sweep(client, scenario, cases, {"max_shift_duration_s": 0.9}, on_result=on_result,
                           journal=journal, timeout_s=120)
        victim_proc = by_pid[pids[killed["address"]]]
        assert victim_proc.wait(timeout=10) == -signal.SIGKILL
        assert killed["keys"], "the killed worker was running nothing"
        survivor = next(a for a in pids if a != killed["address"])

        # every row, in run order, each computed once and successfully
        assert [r["run_id"] for r in rows] == [c.run_id for c in cases]
        assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
        # the runs the killed worker had were redone by the survivor
        killed_ids = {int(k.split("-")[3]) for k in killed["keys"]}
        for r in rows:
            if r["run_id"] in killed_ids:
                assert r["worker"] == survivor
        # the journal has every row too (written as they came)
        assert len(S.read_results(journal)) == len(cases)
        # the scheduler knows the worker is gone
        assert list(client.scheduler_info()["workers"]) == [survivor]

        # rows are the same as direct runs of the same parameters (deterministic runs)
        for r in (rows[0], next(r for r in rows if r["run_id"] in killed_ids), rows[-1]):
            metrics, summary = _direct_row(scenario, cases[r["run_id"]].params)
            assert {k: r[k] for k in S.METRICS} == metrics
            done = [s for s in summary["shifts"] if s["duration_s"] is not None]
            assert r["n_shifts"] == len(done) >= 2
            assert r["max_shift_duration_s"] == max(s["duration_s"] for s in done)
            assert r["max_jerk_m_s3"] == max(s["max_abs_jerk_m_s3"] for s in done)
            assert r["pass"] == (r["max_shift_duration_s"] <= 0.9)
        # the parameters did act: heavier car and longer torque phase give other results
        assert len({r["max_friction_energy_j"] for r in rows}) > 1
    finally:
        client.close()

    # the CLI on the same scheduler (only the survivor left): --scheduler ADDRESS
    out = tmp_path / "cli.parquet"
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT, encoding="utf-8")
    rc = main(["sweep", str(scen), "--grid", "tcm.shift.torque_phase_s=0.1,0.2", "--scheduler", address,
               "--timeout", "120", "-o", str(out)])
    assert rc == 0
    got = S.read_results(out)
    assert [r["tcm.shift.torque_phase_s"] for r in got] == [0.1, 0.2]
    assert all(r["status"] == "ok" for r in got)
    metrics, _ = _direct_row(scenario, {"tcm.shift.torque_phase_s": "0.2"})
    assert {k: got[1][k] for k in S.METRICS} == metrics
    assert not out.with_name(out.name + ".partial.csv").exists()


def test_timeout_bounds_a_sweep_without_workers(cluster, scenario, tmp_path):
    """A scheduler with no worker: the sweep does not hang, every run is an error row."""
    from distributed import Client
    client = Client(cluster.start_scheduler(), timeout=30)
    try:
        cases = S.build_cases(S.SweepSpec(grid={"plant.vehicle.mass_kg": ["1300", "1500"]}))
        t = time.monotonic()
        rows = S.run_sweep(client, scenario, cases, timeout_s=2.0)
        assert time.monotonic() - t < 20
    finally:
        client.close()
    assert [r["run_id"] for r in rows] == [0, 1]
    assert all(r["status"] == "error" and "not finished within" in r["error"] for r in rows)


def test_local_cluster_default_keeps_error_rows(scenario_file, tmp_path, capsys, monkeypatch):
    """Default local cluster (1 worker here); a run whose parameters the plant refuses is an error row, the others run."""
    import psutil
    started, listening = [], set()
    original = S.local_client

    def local_client(n):
        client, cluster = original(n)
        started.append(n)
        me = psutil.Process()
        for p in [me, *me.children(recursive=True)]:
            listening.update(c.laddr.ip for c in p.net_connections("tcp") if c.status == "LISTEN")
        return client, cluster

    monkeypatch.setattr(sweep_cli, "local_client", local_client)
    out = tmp_path / "sweep.csv"
    plot = tmp_path / "heat.png"
    rc = main(["sweep", str(scenario_file), "--grid", "tcm.shift.torque_phase_s=0.1,0.2",
               "--grid", "plant.engine.inertia_kgm2=0.2,0", "--workers", "1", "--timeout", "120", "-o", str(out),
               "--limits", "max_shift_duration_s=0.9,max_jerk_m_s3=60", "--plot", "max_shift_duration_s",
               "--plot-out", str(plot)])
    err = capsys.readouterr().err
    assert rc == 1, err                          # some runs failed: exit 1, results written all the same
    assert started == [1] and listening == {"127.0.0.1"}
    rows = S.read_results(out)
    assert [r["run_id"] for r in rows] == [0, 1, 2, 3]
    assert [r["status"] for r in rows] == ["ok", "error", "ok", "error"]
    for r in rows:
        if r["status"] == "error":
            assert r["plant.engine.inertia_kgm2"] == 0
            assert "ParamError" in r["error"] and "must be > 0" in r["error"]
            assert r["pass"] is False and r["failed_limits"] == "error" and r["n_shifts"] is None
        else:
            assert r["error"] is None and r["n_shifts"] >= 2
            ok = r["max_shift_duration_s"] <= 0.9 and r["max_jerk_m_s3"] <= 60
            assert r["pass"] is ok
            assert (r["failed_limits"] is None) is ok
    assert "sweep: 4/4 done, 2 failed" in err
    assert "must be > 0" in err
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "sweep.csv.partial.csv").exists()
    # the same parameters directly: identical metrics
    from hil.rig.scenario import load_scenario
    metrics, _ = _direct_row(load_scenario(str(scenario_file)), {"tcm.shift.torque_phase_s": "0.2",
                                                                   "plant.engine.inertia_kgm2": "0.2"})
    assert {k: rows[2][k] for k in S.METRICS} == metrics


# --------------------------------------------------------------------------
# validation before anything runs
# --------------------------------------------------------------------------

@pytest.fixture
def no_cluster(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("a cluster was started before the sweep was validated")
    monkeypatch.setattr(sweep_cli, "local_client", fail)
    monkeypatch.setattr(sweep_cli, "connect", fail)


@pytest.mark.parametrize("args,message", [
    (["--grid", "plant.vehicle.mas_kg=1300,1500"], "unknown plant parameter 'plant.vehicle.mas_kg' (did you mean plant.vehicle.mass_kg?)"),
    (["--grid", "tcm.shift.torque_phase=0.1"], "unknown TCM calibration 'tcm.shift.torque_phase'"),
    (["--grid", "vehicle.mass_kg=1300"], "names start with plant. or tcm."),
    (["--grid", "plant.vehicle.mass_kg=1300,heavy"], "'heavy' is not a number"),
    (["--grid", "plant.vehicle.mass_kg="], "expected KEY=V1,V2"),
    (["--random", "plant.vehicle.mass_kg=1500:1300", "--samples", "3"], "LO <= HI"),
    (["--random", "plant.vehicle.mass_kg=1300:1500"], "--random needs --samples"),
    (["--grid", "plant.vehicle.mass_kg=1300", "--limits", "max_duration=1"], "no such metric"),
    (["--grid", "plant.vehicle.mass_kg=1300", "--plot", "speed"], "--plot 'speed': no such metric"),
    ([], "nothing to sweep"),
])
def test_bad_sweep_is_refused_before_running(args, message, scenario_file, tmp_path, capsys, no_cluster):
    out = tmp_path / "r.csv"
    assert main(["sweep", str(scenario_file), *args, "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_bad_output_suffix_and_scenario(scenario_file, tmp_path, capsys, no_cluster):
    assert main(["sweep", str(scenario_file), "--grid", "plant.vehicle.mass_kg=1300", "-o", str(tmp_path / "r.xlsx")]) == 2
    assert "suffix must be one of .csv, .parquet, .pq" in capsys.readouterr().err
    assert main(["sweep", "nosuch", "--grid", "plant.vehicle.mass_kg=1300", "-o", str(tmp_path / "r.csv")]) == 2
    assert "no scenario 'nosuch'" in capsys.readouterr().err


# --------------------------------------------------------------------------
# the pieces
# --------------------------------------------------------------------------

def test_grid_values_and_cases():
    assert sweep_spec.split_values("0.1,0.15, 0.2") == ["0.1", "0.15", "0.2"]
    assert sweep_spec.split_values("[1,2],[3,4]") == ["[1,2]", "[3,4]"]
    spec = S.SweepSpec(grid=S.parse_grid(["tcm.shift.torque_phase_s=0.1,0.2", "plant.vehicle.mass_kg=1300,1500,1700"]))
    cases = S.build_cases(spec)
    assert len(cases) == 6 and [c.run_id for c in cases] == list(range(6))
    assert cases[1].params == {"tcm.shift.torque_phase_s": "0.1", "plant.vehicle.mass_kg": "1500"}   # last fastest
    rnd = S.SweepSpec(grid={"tcm.shift.torque_phase_s": ["0.1", "0.2"]},
                      random=S.parse_random(["plant.vehicle.mass_kg=1200:1700"]), samples=3, seed=7)
    a, b = S.build_cases(rnd), S.build_cases(rnd)
    assert a == b and len(a) == 6                                         # same seed, same values
    masses = [float(c.params["plant.vehicle.mass_kg"]) for c in a]
    assert all(1200 <= m <= 1700 for m in masses) and masses[:3] == masses[3:]
    assert S.build_cases(S.SweepSpec(random=rnd.random, samples=3, seed=8)) != S.build_cases(
        S.SweepSpec(random=rnd.random, samples=3, seed=7))
    S.validate_keys(rnd)
    assert S.parse_limits(["max_shift_duration_s=0.8,max_jerk_m_s3=60"]) == {"max_shift_duration_s": 0.8,
                                                                             "max_jerk_m_s3": 60.0}


def test_judge_limits():
    row = {"status": "ok", "max_shift_duration_s": 0.85, "max_jerk_m_s3": 30.0, "time_0_100_kmh_s": None}
    assert S.judge(dict(row), {"max_shift_duration_s": 0.9})["pass"] is True
    r = S.judge(dict(row), {"max_shift_duration_s": 0.8, "time_0_100_kmh_s": 12})
    assert r["pass"] is False and r["failed_limits"] == "max_shift_duration_s=0.85>0.8;time_0_100_kmh_s=n/a"
    assert S.judge({"status": "error"}, {})["pass"] is False


def test_results_round_trip_csv_and_parquet(tmp_path):
    keys = ["tcm.shift.torque_phase_s", "plant.engine.full_load_speed_rpm"]
    base = {k: None for k in S.METRICS}
    rows = [S.judge({"run_id": 0, keys[0]: "0.1", keys[1]: "[1,2]", **base, "n_shifts": 2,
                     "max_shift_duration_s": 0.62, "stalled": False, "energy_balance_error": 3.85e-06,
                     "status": "ok", "error": None, "worker": "tcp://127.0.0.1:1", "wall_s": 0.3}, {}),
            S.judge({"run_id": 1, keys[0]: "0.2", keys[1]: "[2,1]", **base, "status": "error",
                     "error": "ValueError: x, y", "worker": None, "wall_s": None}, {})]
    for suffix in (".csv", ".parquet"):
        p = tmp_path / f"r{suffix}"
        S.write_results(rows, keys, p)
        got = S.read_results(p)
        assert list(got[0]) == S.columns_for(keys)
        assert got[0]["energy_balance_error"] == 3.85e-06 and got[0]["max_shift_duration_s"] == 0.62
        assert got[0]["stalled"] is False and got[0]["pass"] is True and got[0]["n_shifts"] == 2
        assert got[1]["error"] == "ValueError: x, y" and got[1]["n_shifts"] is None and got[1]["pass"] is False
        assert got[0][keys[0]] == 0.1 and got[1][keys[1]] == "[2,1]"


def test_plot_1d_and_random(tmp_path):
    base = {k: None for k in S.METRICS}
    rows = [{"run_id": i, "tcm.shift.torque_phase_s": v, **base, "status": "ok", "max_shift_duration_s": d}
            for i, (v, d) in enumerate([("0.1", 0.6), ("0.2", 0.7), ("0.3", None)])]
    spec = S.SweepSpec(grid={"tcm.shift.torque_phase_s": ["0.1", "0.2", "0.3"]})
    p = S.plot_results(rows, spec, "max_shift_duration_s", tmp_path / "one.png")
    assert p.read_bytes()[:4] == b"\x89PNG"
    spec = S.SweepSpec(random={"plant.vehicle.mass_kg": (1200.0, 1700.0)}, samples=3)
    rows = [{"run_id": i, "plant.vehicle.mass_kg": repr(m), **base, "status": "ok", "max_jerk_m_s3": j}
            for i, (m, j) in enumerate([(1250.0, 30.0), (1400.0, 35.0), (1650.0, 40.0)])]
    p = S.plot_results(rows, spec, "max_jerk_m_s3", tmp_path / "rnd.png")
    assert p.read_bytes()[:4] == b"\x89PNG"
