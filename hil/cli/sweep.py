"""``dct-hil sweep``: the command line of :mod:`hil.tools.sweep`."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from hil.tools.sweep import (
    DEFAULT_RETRIES,
    DESCRIPTION,
    HELP,
    Progress,
    connect,
    local_client,
    run_sweep,
)
from hil.tools.sweep_results import (
    METRICS,
    OUTPUT_SUFFIXES,
    plot_results,
    write_results,
)
from hil.tools.sweep_spec import (
    SweepError,
    SweepSpec,
    build_cases,
    parse_grid,
    parse_limits,
    parse_random,
    validate_keys,
)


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
    from hil.rig.options import UsageError
    from hil.rig.scenario import load_scenario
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
