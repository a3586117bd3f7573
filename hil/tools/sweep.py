"""``dct-hil sweep``: lockstep runs over a grid (or random samples) of parameters, on Dask.

    dct-hil sweep case1 --grid tcm.shift.torque_phase_s=0.1,0.15,0.2 \\
        --grid plant.vehicle.mass_kg=1300,1500 -o sweep.csv --limits max_shift_duration_s=0.8
    dct-hil sweep case1 --random plant.vehicle.mass_kg=1200:1700 --samples 50 --seed 1 -o s.parquet
    dct-hil sweep case1 --grid ... --scheduler tcp://scheduler-host:8786 -o sweep.parquet

Keys are the dotted names of ``--set`` (``dct-hil params`` lists them).  ``--grid KEY=V1,V2,...``
gives the values of one key (a list value in brackets: ``KEY=[1,2],[3,4]``); every combination of
all grids is run (the last --grid varies fastest).  ``--random KEY=LO:HI`` draws ``--samples N``
values uniformly from [LO, HI] (seed ``--seed``, default 0: the same sweep twice gives the same
values); with grids too, every grid combination is run with every sample.

Each run is one Dask task (``retries`` against exceptions in the task; a run on a worker that
dies is redone on another one by the scheduler).  By default a local cluster of ``--workers``
single-threaded worker processes is started on 127.0.0.1; ``--scheduler ADDRESS`` uses a running
``dask scheduler`` instead, whose workers must have this package installed (same version).

Results: one row per run in run order -- the parameters, ``status`` (ok / error), ``pass``
(status ok and every ``--limits METRIC=MAX`` held; a metric that was not measured, e.g. no shift,
fails its limit), ``failed_limits``, the metrics of :data:`METRICS`, the ``error`` text, the
``worker`` and the run's ``wall_s``.  CSV (``.csv``) or Parquet (``.parquet``, ``.pq``) by the
suffix of ``-o``.  While the sweep runs every finished row is appended to ``RESULTS.partial.csv``
(removed once the results are written), so an interrupted sweep keeps what was done.
A failing run is a row with status ``error``; it never stops the sweep (exit status 1 when any run
failed, 0 otherwise; limits failed are results, not errors; 2 for a bad command line).

``--plot METRIC`` draws the metric over the swept parameters (matplotlib): one parameter: metric
against it; two: a heat map (the worst, i.e. largest, value over the other parameters per cell);
random samples: a scatter.
"""
from __future__ import annotations

import csv
import math
import sys
import time
import traceback
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from hil.tools.sweep_results import (columns_for, csv_value, plot_results, read_results,
                            write_results)
from hil.tools.sweep_spec import METRICS, Case, SweepSpec, build_cases, parse_grid, parse_limits, parse_random, split_key, validate_keys

__all__ = ["METRICS", "SweepSpec", "Case", "parse_grid", "parse_random", "parse_limits", "build_cases",
           "validate_keys", "run_case", "run_metrics", "run_sweep", "write_results", "read_results",
           "plot_results"]

DEFAULT_RETRIES = 2


# --------------------------------------------------------------------------
# specification
# --------------------------------------------------------------------------

# --------------------------------------------------------------------------
# one run (executed on a worker)
# --------------------------------------------------------------------------

def _max(values: Iterable[float | None]) -> float | None:
    vs = [v for v in values if v is not None]
    return max(vs) if vs else None


def run_metrics(result) -> dict[str, Any]:
    """The :data:`METRICS` of one :class:`hil.rig.runner.RunResult` (deterministic)."""
    import numpy as np
    from hil.testing.metrics import summarize
    from hil.rig.runner import tcm_adaptation
    tr = result.trace
    m = summarize(tr)
    shifts = m["shifts"]
    done = [s for s in shifts if s["duration_s"] is not None]
    pt = result.plant.powertrain
    s12 = next((s for s in done if s["from_gear"] == 1 and s["to_gear"] == 2), None)
    fric = [s["friction_energy_j"] for s in done]
    launch = m["launch"] or {}
    adapt = tcm_adaptation(result)
    return {
        "n_shifts": len(done),
        "n_incomplete_shifts": len(shifts) - len(done),
        "max_shift_duration_s": _max(s["duration_s"] for s in done),
        "max_jerk_m_s3": _max(s["max_abs_jerk_m_s3"] for s in done),
        "max_jerk_lp_m_s3": _max(s["max_abs_jerk_lp_m_s3"] for s in done),
        "min_accel_m_s2": min((s["min_accel_m_s2"] for s in done), default=None),
        "total_friction_energy_j": round(sum(fric), 1) if fric else None,
        "max_friction_energy_j": _max(fric),
        "shift_1_2_duration_s": s12["duration_s"] if s12 else None,
        "negative_offgoing_torque_shifts": sum(bool(s["negative_offgoing_torque"]) for s in done),
        "launch_duration_s": launch.get("duration_s"),
        "launch_friction_energy_j": launch.get("friction_energy_j"),
        "max_launch_lock_jerk_m_s3": _max(lc["lock_jerk_m_s3"] for lc in m["launches"]),
        "max_preselection_jerk_m_s3": _max(e["max_abs_jerk_m_s3"] for e in m["preselections"]),
        "time_0_100_kmh_s": m["time_0_100_kmh_s"],
        "v_max_kmh": m["v_max_kmh"],
        "engine_rpm_min": m["engine_rpm_min_in_gear"],
        "clutch_temp_max_c": round(float(max(np.max(tr["clutch_temp_c1_c"]), np.max(tr["clutch_temp_c2_c"]))), 1),
        "stalled": bool(pt.stalled),
        "energy_balance_error": float(pt.energy_balance_error()),
        "frame_errors": int(result.frame_errors),
        "friction_ratio_c1": adapt["c1"]["ratio"] if adapt else None,
        "friction_ratio_c2": adapt["c2"]["ratio"] if adapt else None,
    }


def _error_text(e: BaseException) -> str:
    tb = traceback.extract_tb(e.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno} in {tb[-1].name})" if tb else ""
    return f"{type(e).__name__}: {e}{where}"


def _worker_address() -> str | None:
    try:
        from distributed import get_worker
        return get_worker().address
    except Exception:       # noqa: BLE001 - not on a worker (direct call)
        return None


def run_case(case: Case, scenario) -> dict[str, Any]:
    """One lockstep run of ``scenario`` with the case's overrides -> its result row (never raises
    for a failing run: the row has status ``error`` and the error text)."""
    from plant.params import load_params
    from tcm.calibration import load_calibration
    from hil.rig.runner import run_lockstep
    row: dict[str, Any] = {"run_id": case.run_id, **case.params}
    t0 = time.perf_counter()
    try:
        plant_over = {split_key(k)[1]: v for k, v in case.params.items() if k.startswith("plant.")}
        tcm_over = {split_key(k)[1]: v for k, v in case.params.items() if k.startswith("tcm.")}
        params = load_params().with_overrides(plant_over)
        cal = load_calibration(tcm_over)
        result = run_lockstep(scenario, params, cal)
        row.update(run_metrics(result))
        row["status"] = "ok"
        row["error"] = None
    except Exception as e:  # noqa: BLE001 - every failure of one run is a row, never the sweep's end
        row.update({k: None for k in METRICS})
        row["status"] = "error"
        row["error"] = _error_text(e)
    row["worker"] = _worker_address()
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row


def error_row(case: Case, text: str) -> dict[str, Any]:
    return {"run_id": case.run_id, **case.params, **{k: None for k in METRICS}, "status": "error",
            "error": text, "worker": None, "wall_s": None}


def judge(row: dict[str, Any], limits: dict[str, float]) -> dict[str, Any]:
    """Add ``pass`` and ``failed_limits`` to a row."""
    if row.get("status") != "ok":
        row["pass"] = False
        row["failed_limits"] = "error"
        return row
    failed = []
    for name, hi in limits.items():
        v = row.get(name)
        if v is None or (isinstance(v, float) and math.isnan(v)):
            failed.append(f"{name}=n/a")
        elif float(v) > hi:
            failed.append(f"{name}={v}>{hi:g}")
    row["pass"] = not failed
    row["failed_limits"] = ";".join(failed) or None
    return row


# --------------------------------------------------------------------------
# the sweep on Dask
# --------------------------------------------------------------------------

class Progress:
    """``sweep: 12/40 done, 1 failed, 3.1 runs/s, ETA 9 s`` on stderr (one rewritten line on a
    terminal, a line every few seconds otherwise)."""

    def __init__(self, total: int, stream=None, every_s: float = 5.0):
        self.total, self.stream, self.every_s = total, stream or sys.stderr, every_s
        self.done = self.failed = 0
        self.t0 = time.perf_counter()
        self._last = -math.inf
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += not ok
        now = time.perf_counter()
        if self.tty or now - self._last >= self.every_s or self.done == self.total:
            self._last = now
            el = now - self.t0
            rate = self.done / el if el > 0 else 0.0
            eta = (self.total - self.done) / rate if rate > 0 else math.inf
            line = (f"sweep: {self.done}/{self.total} done, {self.failed} failed, {rate:.2f} runs/s, "
                    f"ETA {eta:.0f} s" if self.done < self.total else
                    f"sweep: {self.done}/{self.total} done, {self.failed} failed in {el:.1f} s ({rate:.2f} runs/s)")
            if self.tty:
                self.stream.write("\r\033[K" + line + ("\n" if self.done == self.total else ""))
            else:
                self.stream.write(line + "\n")
            self.stream.flush()


def run_sweep(client, scenario, cases: Sequence[Case], limits: dict[str, float] | None = None, *,
              retries: int = DEFAULT_RETRIES, on_result: Callable[[dict, int, int], None] | None = None,
              progress: Progress | None = None, journal: Path | None = None,
              timeout_s: float | None = None) -> list[dict[str, Any]]:
    """Run every case as its own task on ``client`` -> rows in run order.

    A run that raises is an error row (from the task itself); a task that still fails after
    ``retries`` (or whose workers kept dying: ``KilledWorker``) is an error row too, and so is
    every run not finished ``timeout_s`` after the start (their tasks are cancelled). ``on_result``
    is called with each row as it arrives, ``journal`` gets it appended as CSV.
    """
    from distributed import as_completed
    limits = limits or {}
    keys = list(dict.fromkeys(k for c in cases for k in c.params))
    cols = columns_for(keys)
    tag = uuid.uuid4().hex[:8]
    futures = {}
    for c in cases:     # the scenario (a few kB) travels with each task: no scattered data to lose
        f = client.submit(run_case, c, scenario, key=f"dct-hil-run-{c.run_id}-{tag}", retries=retries, pure=False)
        futures[f] = c
    rows: dict[int, dict[str, Any]] = {}
    jf = jw = None
    if journal is not None:
        jf = open(journal, "w", encoding="utf-8", newline="")
        jw = csv.DictWriter(jf, fieldnames=cols, extrasaction="ignore")
        jw.writeheader()
        jf.flush()

    def take(case: Case, row: dict[str, Any]) -> None:
        row = judge(row, limits)
        rows[case.run_id] = row
        if jw is not None:
            jw.writerow({k: csv_value(row.get(k)) for k in cols})
            jf.flush()
        if progress is not None:
            progress.update(row["status"] == "ok")
        if on_result is not None:
            on_result(row, len(rows), len(cases))

    try:
        try:
            for fut in as_completed(list(futures), timeout=timeout_s):
                case = futures[fut]
                try:
                    row = fut.result()
                except Exception as e:  # noqa: BLE001 - KilledWorker, unpicklable, retries used up
                    row = error_row(case, f"task failed: {type(e).__name__}: {e}")
                take(case, row)
                fut.release()
        except TimeoutError:
            for fut, case in futures.items():
                if case.run_id not in rows:
                    take(case, error_row(case, f"not finished within the sweep timeout of {timeout_s:g} s"))
    finally:
        if jf is not None:
            jf.close()
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
    return [rows[c.run_id] for c in cases if c.run_id in rows]


def local_client(workers: int):
    """A LocalCluster of ``workers`` single-threaded processes on 127.0.0.1 and its client."""
    import logging
    from distributed import Client, LocalCluster
    # no dashboard; the scheduler's plain HTTP endpoints (health, metrics) on a free loopback port,
    # not on the default 8787 that another cluster may hold
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           scheduler_port=0, dashboard_address=None, silence_logs=logging.ERROR,
                           scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    return Client(cluster), cluster


def connect(address: str, timeout_s: float = 15.0):
    from distributed import Client
    try:
        return Client(address, timeout=timeout_s)
    except (OSError, TimeoutError) as e:
        raise OSError(f"--scheduler {address}: cannot connect: {e}") from None




# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------

HELP = "run a scenario over a grid / random samples of parameters in parallel on Dask"
DESCRIPTION = __doc__.split("\n", 1)[1].lstrip("\n").rstrip()
