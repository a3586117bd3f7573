"""Sweep throughput on Dask: runs per second with 1 and 2 local workers, and the cost of a task.

    python bench/sweep.py [--runs 12] [--duration 8] [--noop 200]

The same grid (``--runs`` values of tcm.shift.torque_phase_s on a ``--duration`` s launch at
60 % pedal) is run three ways, side by side: in this process one after the other (no Dask), on a
LocalCluster of 1 single-threaded worker process and on one of 2.  Each cluster is warmed up first
(one run per worker: process start, imports and the numba cache load are not timed).  Printed per
way: wall time, runs/s, speed-up over 1 worker, and the per-run overhead = (wall x workers / runs)
- mean run time measured inside the task.  Then a trivial task's round trip (submit + result, one
at a time) and the throughput of trivial tasks submitted together, against a run's duration.
The load average before and after is printed: on a shared 2-core machine 2 workers also compete
with the scheduler and this client.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time


def _noop(i: int) -> int:
    return i


def _load() -> str:
    a, b, c = os.getloadavg()
    return f"{a:.2f} {b:.2f} {c:.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--noop", type=int, default=200, help="trivial tasks for the overhead figures")
    args = ap.parse_args(argv)

    from distributed import wait

    from hil.tools import sweep as S
    from hil.rig.scenario import parse_scenario

    scenario = parse_scenario(f'name = "bench"\nduration_s = {args.duration}\napp_pct = [[0.0, 0.0], [0.5, 60.0]]\n',
                              "bench.toml")
    values = [f"{0.08 + 0.01 * i:.2f}" for i in range(args.runs)]
    spec = S.SweepSpec(grid={"tcm.shift.torque_phase_s": values})
    S.validate_keys(spec)
    cases = S.build_cases(spec)
    print(f"$ python bench/sweep.py {' '.join(argv if argv is not None else sys.argv[1:])}".rstrip())
    print(f"{len(cases)} runs of a {args.duration:g} s scenario; {os.cpu_count()} CPUs; load average {_load()}")

    results = {}
    # 0: in this process, no Dask
    S.run_case(cases[0], scenario)                                   # warm: imports, numba cache
    t = time.perf_counter()
    rows = [S.run_case(c, scenario) for c in cases]
    results["direct (no Dask)"] = (time.perf_counter() - t, 1, rows)
    reference = {r["run_id"]: {k: r[k] for k in S.METRICS} for r in rows}

    noop = {}
    for n in (1, 2):
        client, cluster = S.local_client(n)
        try:
            client.wait_for_workers(n, timeout=60)
            warm = [client.submit(S.run_case, cases[i % len(cases)], scenario, pure=False,
                                  workers=[w], allow_other_workers=False)
                    for i, w in enumerate(client.scheduler_info()["workers"])]
            wait(warm)
            t = time.perf_counter()
            rows = S.run_sweep(client, scenario, cases)
            results[f"{n} worker{'s' if n > 1 else ''}"] = (time.perf_counter() - t, n, rows)
            bad = [r["run_id"] for r in rows if {k: r[k] for k in S.METRICS} != reference[r["run_id"]]]
            if bad:
                print(f"warning: runs {bad} differ from the direct runs")
            if n == 1:
                client.submit(_noop, -1, pure=False).result()
                lat = []
                for i in range(args.noop):
                    t = time.perf_counter()
                    client.submit(_noop, i, pure=False).result()
                    lat.append(time.perf_counter() - t)
                t = time.perf_counter()
                futs = [client.submit(_noop, i, pure=False) for i in range(args.noop)]
                client.gather(futs)
                noop = {"median_s": statistics.median(lat), "p90_s": sorted(lat)[int(0.9 * len(lat))],
                        "batch_per_s": args.noop / (time.perf_counter() - t)}
        finally:
            client.close()
            cluster.close()

    print(f"\n{'':18} {'wall_s':>7} {'runs/s':>7} {'speed-up':>8} {'run_s mean':>10} {'overhead/run_s':>14}")
    base = None
    for name, (wall, n, rows) in results.items():
        run_s = statistics.mean(r["wall_s"] for r in rows)
        rate = len(rows) / wall
        if name.startswith("1 worker"):
            base = rate
        speed = f"{rate / base:8.2f}" if base and not name.startswith("direct") else f"{'-':>8}"
        over = wall * n / len(rows) - run_s
        print(f"{name:18} {wall:7.2f} {rate:7.2f} {speed} {run_s:10.3f} {over:14.3f}")
    run_s = statistics.mean(r["wall_s"] for r in results["1 worker"][2])
    print(f"\ntrivial task round trip (submit + result, 1 worker): median {noop['median_s'] * 1e3:.2f} ms, "
          f"p90 {noop['p90_s'] * 1e3:.2f} ms = {noop['median_s'] / run_s * 100:.1f} % of a run ({run_s:.3f} s)")
    print(f"trivial tasks submitted together: {noop['batch_per_s']:.0f} tasks/s "
          f"({1e3 / noop['batch_per_s']:.2f} ms each)")
    print(f"load average after: {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
