"""Does a change move behaviour? Every bundled scenario at two git revisions, compared byte for byte.

    python bench/compare_revisions.py [OLD [NEW]] [--scenarios case1,case2] [--bench N] [--keep]

OLD defaults to ``HEAD~1``, NEW to the working tree (``WORKTREE``: uncommitted changes included).
Each revision is checked out in a worktree of its own under a temporary directory and runs as
subprocesses with that worktree first on ``sys.path`` (``python -m hil run NAME --out DIR``), the
two revisions side by side. Compared, per scenario: ``can.log`` and ``trace.csv`` byte for byte,
``summary.json`` with the wall-clock keys (``wall_s``, ``realtime_factor``) taken out; then the
replay-tcm reference drives of ``tests/data/reference/`` (their ``.toml`` run as above, the can.log
against the stored ``.log.gz``). Exit 0 when everything is identical, 1 otherwise (the first
differing line of each file is printed).

``--bench N``: afterwards, the Case 1 lockstep (``hil.rig.runner.run_lockstep``) N times per revision,
the two interleaved in one run, each a fresh process with numba's cache warm; prints the best and
median wall time of each and their ratio (the machine is shared: read the ratio, not the seconds).
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import gzip
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKTREE = "WORKTREE"
#: summary.json keys that measure the machine, not the drive
WALL_KEYS = ("wall_s", "realtime_factor")
BENCH_SNIPPET = """
import os, sys, time
if os.path.exists(os.path.join(sys.argv[1], "hil", "rig", "runner.py")):   # hil/ by subsystem
    from hil.rig import runner
    from hil.rig.scenario import load_scenario
else:                                  # the flat hil/ before it
    from hil import runner
    from hil.scenario import load_scenario
from plant.params import load_params
from tcm.calibration import load_calibration
assert runner.__file__.startswith(sys.argv[1]), runner.__file__
s, p, c = load_scenario('case1'), load_params(), load_calibration()
t0 = time.perf_counter(); runner.run_lockstep(s, p, c); print(time.perf_counter() - t0)
"""


def git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def checkout(rev: str, where: Path) -> Path:
    """A worktree of ``rev`` at ``where`` (for WORKTREE: a copy of the tracked and untracked files)."""
    if rev == WORKTREE:
        files = git("ls-files", "--cached", "--others", "--exclude-standard", "-z").split("\0")
        for f in filter(None, files):
            src = ROOT / f
            if src.is_file():
                (where / f).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, where / f)
        return where
    git("worktree", "add", "--detach", str(where), rev)
    return where


def env_for(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)
    env.pop("NUMBA_DISABLE_JIT", None)
    return env


def scenario_names(tree: Path) -> list[str]:
    return sorted(p.stem for p in (tree / "hil" / "scenarios").glob("*.toml"))


def run_one(tree: Path, scenario: str, out: Path) -> tuple[int, str]:
    r = subprocess.run([sys.executable, "-m", "hil", "run", scenario, "--out", str(out)], cwd=tree,
                       env=env_for(tree), capture_output=True, text=True)
    return r.returncode, r.stderr[-2000:]


def run_all(tree: Path, jobs: list[tuple[str, str]], outdir: Path) -> dict[str, tuple[int, str]]:
    """``jobs``: (label, scenario argument); results under ``outdir/label``."""
    return {label: run_one(tree, arg, outdir / label) for label, arg in jobs}


def first_difference(a: bytes, b: bytes) -> str:
    la, lb = a.splitlines(), b.splitlines()
    for i, (x, y) in enumerate(zip(la, lb)):
        if x != y:
            return f"line {i + 1}:\n      old {x[:160]!r}\n      new {y[:160]!r}"
    return f"lengths differ: {len(la)} lines against {len(lb)}"


def summary_without_wall(path: Path) -> bytes:
    doc = json.loads(path.read_text(encoding="utf-8"))
    for k in WALL_KEYS:
        doc.pop(k, None)
    return (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode()


def compare(label: str, old: Path, new: Path) -> list[str]:
    problems = []
    for name in ("can.log", "trace.csv", "summary.json"):
        a, b = old / name, new / name
        if not a.exists() or not b.exists():
            problems.append(f"{label}/{name}: missing ({'old' if not a.exists() else 'new'})")
            continue
        da, db = ((summary_without_wall(a), summary_without_wall(b)) if name == "summary.json"
                  else (a.read_bytes(), b.read_bytes()))
        if da != db:
            problems.append(f"{label}/{name}: differs at {first_difference(da, db)}")
    return problems


def bench(trees: dict[str, Path], runs: int) -> None:
    times: dict[str, list[float]] = {k: [] for k in trees}
    for _ in range(runs + 1):                       # the first round warms numba's cache
        for label, tree in trees.items():
            r = subprocess.run([sys.executable, "-c", BENCH_SNIPPET, str(tree)], cwd=tree, env=env_for(tree),
                               capture_output=True, text=True, check=True)
            times[label].append(float(r.stdout.split()[-1]))
    (a, ta), (b, tb) = [(k, v[1:]) for k, v in times.items()]
    print(f"\ncase1 run_lockstep, {runs} runs each, interleaved (load {os.getloadavg()[0]:.2f}):")
    for k, t in ((a, ta), (b, tb)):
        print(f"  {k:>8}: best {min(t):.3f} s, median {statistics.median(t):.3f} s")
    print(f"  new/old: best {min(tb) / min(ta):.3f}, median {statistics.median(tb) / statistics.median(ta):.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old", nargs="?", default="HEAD~1")
    ap.add_argument("new", nargs="?", default=WORKTREE)
    ap.add_argument("--scenarios", help="comma-separated names (default: every bundled scenario of OLD)")
    ap.add_argument("--bench", type=int, default=0, metavar="N", help="then time case1 N times per revision")
    ap.add_argument("--keep", action="store_true", help="keep the worktrees and outputs (path printed)")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="compare-revisions-"))
    trees: dict[str, Path] = {}
    try:
        labels = {"old": args.old, "new": args.new}
        for label, rev in labels.items():
            trees[label] = checkout(rev, tmp / label)
        names = args.scenarios.split(",") if args.scenarios else scenario_names(trees["old"])
        refs = sorted((trees["old"] / "tests" / "data" / "reference").glob("*.toml"))
        jobs = [(n, n) for n in names] + [(f"reference/{p.stem}", f"tests/data/reference/{p.name}") for p in refs]
        print(f"old {args.old} ({git('rev-parse', '--short', args.old) if args.old != WORKTREE else 'working tree'}), "
              f"new {args.new if args.new == WORKTREE else git('rev-parse', '--short', args.new)}: "
              f"{len(names)} scenarios and {len(refs)} reference drives")
        with cf.ThreadPoolExecutor(2) as ex:          # the two revisions side by side
            futs = {label: ex.submit(run_all, trees[label], jobs, tmp / f"out-{label}") for label in trees}
            results = {label: f.result() for label, f in futs.items()}
        problems = []
        for label, _ in jobs:
            for side in trees:
                rc, err = results[side][label]
                if rc != 0:
                    problems.append(f"{label}: {side} exited {rc}: {err.strip().splitlines()[-1] if err.strip() else ''}")
            if all(results[side][label][0] == 0 for side in trees):
                found = compare(label, tmp / "out-old" / label, tmp / "out-new" / label)
                if label.startswith("reference/"):
                    stored = trees["new"] / "tests" / "data" / "reference" / f"{label.split('/')[1]}.log.gz"
                    if gzip.decompress(stored.read_bytes()) != (tmp / "out-new" / label / "can.log").read_bytes():
                        found.append(f"{label}: the new revision's can.log differs from its stored {stored.name}")
                problems += found
                print(f"  {label:28s} {'identical' if not found else 'DIFFERS'}")
        for p in problems:
            print("  " + p)
        print(f"{len(jobs)} drives: " + ("all identical (can.log, trace.csv, summary.json less "
                                        f"{', '.join(WALL_KEYS)})" if not problems else f"{len(problems)} differences"))
        if args.bench:
            bench(trees, args.bench)
        return 1 if problems else 0
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            for label, rev in {"old": args.old, "new": args.new}.items():
                if rev != WORKTREE and label in trees:
                    subprocess.run(["git", "worktree", "remove", "--force", str(trees[label])], cwd=ROOT,
                                   capture_output=True)
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
