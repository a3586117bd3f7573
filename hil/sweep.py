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

import argparse
import csv
import itertools
import math
import os
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from .sweep_results import (METRICS, OUTPUT_SUFFIXES, columns_for, csv_value, plot_results, read_results,
                            write_results)

__all__ = ["METRICS", "SweepSpec", "Case", "parse_grid", "parse_random", "parse_limits", "build_cases",
           "validate_keys", "run_case", "run_metrics", "run_sweep", "write_results", "read_results",
           "plot_results", "add_subparser"]

DEFAULT_RETRIES = 2


class SweepError(ValueError):
    """A sweep specification that cannot be run (exit 2)."""


# --------------------------------------------------------------------------
# specification
# --------------------------------------------------------------------------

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
    from plant.params import load_params
    from tcm.calibration import load_calibration
    import difflib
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


# --------------------------------------------------------------------------
# one run (executed on a worker)
# --------------------------------------------------------------------------

def _max(values: Iterable[float | None]) -> float | None:
    vs = [v for v in values if v is not None]
    return max(vs) if vs else None


def run_metrics(result) -> dict[str, Any]:
    """The :data:`METRICS` of one :class:`hil.runner.RunResult` (deterministic)."""
    import numpy as np
    from .metrics import summarize
    from .runner import tcm_adaptation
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
    from .runner import run_lockstep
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


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("sweep", help=HELP, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="built-in name (case1, ...) or a path to a scenario .toml")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="values of one parameter (repeatable; every combination is run)")
    p.add_argument("--random", action="append", default=[], metavar="KEY=LO:HI",
                   help="uniform random values of one parameter (repeatable; with --samples)")
    p.add_argument("--samples", type=int, default=0, metavar="N", help="number of random samples")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running dask scheduler (tcp://HOST:PORT or a scheduler JSON file) "
                        "instead of a local cluster")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: number of CPUs)")
    p.add_argument("--retries", type=int, default=DEFAULT_RETRIES, help="retries of a failing task (default 2)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="give up on runs not finished S seconds after the start (error rows; default: wait)")
    p.add_argument("-o", "--output", required=True, metavar="RESULTS",
                   help="results file: .csv or .parquet (.pq)")
    p.add_argument("--limits", action="append", default=[], metavar="METRIC=MAX,...",
                   help="pass/fail limits (upper bounds), e.g. max_shift_duration_s=0.8,max_jerk_m_s3=60")
    p.add_argument("--plot", metavar="METRIC", help="plot this metric over the swept parameters")
    p.add_argument("--plot-out", metavar="FILE", help="plot file (default RESULTS stem + _METRIC.png)")
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args) -> int:
    from .cli import UsageError
    from .scenario import load_scenario
    out = Path(args.output)
    try:
        if out.suffix.lower() not in OUTPUT_SUFFIXES:
            raise SweepError(f"-o {out}: the suffix must be one of {', '.join(OUTPUT_SUFFIXES)}")
        spec = SweepSpec(parse_grid(args.grid), parse_random(args.random), args.samples, args.seed)
        cases = build_cases(spec)
        limits = parse_limits(args.limits)
        if args.plot is not None and args.plot not in METRICS:
            raise SweepError(f"--plot {args.plot!r}: no such metric; metrics are {', '.join(METRICS)}")
        if args.plot_out and not args.plot:
            raise SweepError("--plot-out needs --plot METRIC")
        if args.workers is not None and args.workers < 1:
            raise SweepError("--workers must be >= 1")
        if args.retries < 0:
            raise SweepError("--retries must be >= 0")
        if args.timeout is not None and not args.timeout > 0:
            raise SweepError("--timeout must be > 0 seconds")
        validate_keys(spec)        # a bad value: ParamError / CalibrationError -> exit 2 in cli.main
    except SweepError as e:
        raise UsageError(str(e)) from None
    scenario = load_scenario(args.scenario)
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UsageError("--plot needs matplotlib: pip install -e .[plot]") from None
    if not out.parent.is_dir():
        raise UsageError(f"-o {out}: directory {out.parent} does not exist")
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise UsageError("sweep needs dask.distributed: pip install -e .[sweep]") from None
    if out.suffix.lower() != ".csv":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise UsageError("Parquet output needs pyarrow: pip install -e .[sweep]") from None

    cluster = None
    if args.scheduler:
        if args.workers is not None:
            print("sweep: --workers is ignored with --scheduler (the scheduler's workers run the sweep)",
                  file=sys.stderr)
        address = args.scheduler
        if Path(address).is_file():
            from distributed import Client
            client = Client(scheduler_file=address, timeout=15)
        else:
            client = connect(address)
        where = f"scheduler {client.scheduler.address}"
    else:
        n = args.workers or os.cpu_count() or 1
        client, cluster = local_client(n)
        where = f"local cluster of {n} worker process{'es' if n != 1 else ''}"
    journal = out.with_name(out.name + ".partial.csv")
    print(f"sweep: {scenario.name}, {len(cases)} runs of {', '.join(spec.keys)} on {where}", file=sys.stderr)
    progress = Progress(len(cases))
    rows: list[dict] = []
    interrupted = False
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        if n_workers == 0:
            print("sweep: the scheduler has no workers yet; the runs wait for one", file=sys.stderr)
        try:
            rows = run_sweep(client, scenario, cases, limits, retries=args.retries, progress=progress,
                             journal=journal, timeout_s=args.timeout)
        except KeyboardInterrupt:
            interrupted = True
            print(f"\nsweep: interrupted; the finished runs are in {journal}", file=sys.stderr)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if interrupted:
        return 130
    write_results(rows, spec.keys, out)
    journal.unlink(missing_ok=True)
    n_err = sum(r["status"] != "ok" for r in rows)
    n_pass = sum(bool(r["pass"]) for r in rows)
    print(f"sweep: {len(rows)} rows -> {out} ({n_pass} pass, {len(rows) - n_pass - n_err} fail limits, "
          f"{n_err} errors)", file=sys.stderr)
    for r in rows:
        if r["status"] != "ok":
            print(f"sweep: run {r['run_id']} ({', '.join(f'{k}={r[k]}' for k in spec.keys)}): {r['error']}",
                  file=sys.stderr)
    if args.plot:
        plot_out = Path(args.plot_out) if args.plot_out else out.with_name(f"{out.stem}_{args.plot}.png")
        plot_results(rows, spec, args.plot, plot_out, title=f"{scenario.name}: {args.plot}")
        print(f"sweep: plot -> {plot_out}", file=sys.stderr)
    return 1 if n_err else 0
