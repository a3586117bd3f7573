"""Start-up time: from launching ``python -m hil run case1 --out DIR`` to its first frame.

    python bench/startup.py [--warm N] [--cold N]

The CLI runs unchanged in a subprocess (``runpy`` of the ``hil`` package with that argv); the
only addition is a wrapper around python-can's ``VirtualBus.send`` that notes the wall-clock time
of the first frame on the bus, and of the first frame after the first physics step (the first
``Powertrain.advance``, where numba's kernel is loaded or compiled), and then ends the process.
Times are from just before the parent starts the subprocess.

* warm: numba's cache (``NUMBA_CACHE_DIR``) already filled by an earlier run;
* cold: ``NUMBA_CACHE_DIR`` pointed at an empty temporary directory, so every numba function the
  run needs is compiled (Python's own bytecode cache stays warm in both).

A second child prints a breakdown of the warm start by phase (imports, DBC, codec, kernel).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_WARM_S = 1.5

CLI_CHILD = r"""
import os, runpy, sys, time
sys.argv = ["hil", "run", "case1", "--out", sys.argv[1]]
# what hil/_entry.py's main() does first; done here because the wrappers below import python-can
from hil._entry import skip_unused_mdf_import
skip_unused_mdf_import(sys.argv[1:])
import can.interfaces.virtual as virtual
import hil.rig.lockstep_bus as lockstep
import plant.physics
state = {"advanced": False, "first": None}
_advance = plant.physics.Powertrain.advance
def advance(self, duration_s):
    _advance(self, duration_s)
    state["advanced"] = True
def timed(_send):
    def send(self, msg, timeout=None):
        now = time.time()
        if state["first"] is None:
            state["first"] = now
        if state["advanced"]:
            mdf = sys.modules.get("asammdf") is not None
            print(f"MARK {state['first']!r} {now!r} {mdf}", flush=True)
            os._exit(0)
        return _send(self, msg, timeout)
    return send
# the run's buses: the lockstep bus by default, python-can's virtual one with --bus virtual
virtual.VirtualBus.send = timed(virtual.VirtualBus.send)
lockstep.LockstepBus.send = timed(lockstep.LockstepBus.send)
plant.physics.Powertrain.advance = advance
runpy.run_module("hil", run_name="__main__", alter_sys=True)
"""

PHASE_CHILD = r"""
import os, sys, time
t0 = float(os.environ["BENCH_T0"])
marks = [("interpreter up", time.time())]
def mark(name):
    marks.append((name, time.time()))
import numpy; mark("import numpy")
import numba; mark("import numba")
from hil._entry import skip_unused_mdf_import; skip_unused_mdf_import(["run", "case1"])
import cantools, can; mark("import cantools, python-can" + (" (and asammdf)" if sys.modules.get("asammdf") else ""))
import dbc; db = dbc.load_database(); mark("import dbc, load the DBC")
enc, rx = dbc.Encoder(), dbc.Receiver(); mark("first Encoder + Receiver (codec generated)")
import plant.kernel, plant.physics, plant.node; mark("import plant")
import tcm.node; mark("import tcm")
import hil.cli, hil.rig.runner, hil.rig.scenario; sc = hil.rig.scenario.load_scenario("case1"); mark("import hil (CLI), load case1")
pt = plant.physics.Powertrain(); mark("Powertrain() (energy fns + kernel from numba's cache)")
pt.advance(0.01); mark("first Powertrain.advance (10 ms)")
prev = t0
for name, t in marks:
    print(f"PHASE {t - prev!r} {t - t0!r} {name}")
    prev = t
"""


def load() -> str:
    a = os.getloadavg()
    return f"{a[0]:.2f} {a[1]:.2f} {a[2]:.2f}"


def cli_start(env: dict) -> tuple[float, float, bool]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.time()
        proc = subprocess.run([sys.executable, "-c", CLI_CHILD, out], env=env, capture_output=True,
                              text=True, timeout=600)
    for line in proc.stdout.splitlines():
        if line.startswith("MARK "):
            first, stepped, mdf = line.split()[1:4]
            return float(first) - t0, float(stepped) - t0, mdf == "True"
    raise RuntimeError(f"no frame seen; rc {proc.returncode}\n{proc.stdout}\n{proc.stderr}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--warm", type=int, default=5, help="warm runs")
    ap.add_argument("--cold", type=int, default=2, help="cold runs")
    args = ap.parse_args(argv)
    print("command:", shlex.join([os.path.basename(sys.executable), *sys.argv]))
    print(f"load average before: {load()}  (cores: {os.cpu_count()})")
    root = Path(__file__).resolve().parents[1]
    base = dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (str(root), os.environ.get("PYTHONPATH", "")) if p))

    t0 = time.time()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    bare = [time.time() - t0]
    for _ in range(2):
        t0 = time.time()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        bare.append(time.time() - t0)

    cli_start(base)  # fill numba's default cache (and the OS file cache) first
    runs = {"warm": [], "cold": []}
    for i in range(max(args.warm, args.cold)):  # interleaved
        if i < args.warm:
            runs["warm"].append(cli_start(base))
        if i < args.cold:
            with tempfile.TemporaryDirectory() as cache:
                runs["cold"].append(cli_start(dict(base, NUMBA_CACHE_DIR=cache)))

    print(f"\n`python -m hil run case1 --out DIR`: seconds from launch "
          f"(python -c pass alone: {min(bare):.3f} s)")
    print(f"   {'':6s} {'runs':>4s} {'first frame':>24s} {'first frame after 1st step':>28s}")
    for kind in ("warm", "cold"):
        f = [a for a, _, _ in runs[kind]]
        s = [b for _, b, _ in runs[kind]]
        if not f:
            continue
        print(f"   {kind:6s} {len(f):4d} {min(f):10.3f} best {statistics.median(f):6.3f} med "
              f"{min(s):12.3f} best {statistics.median(s):6.3f} med")
    warm_first = min(a for a, _, _ in runs["warm"])
    warm_step = min(b for _, b, _ in runs["warm"])
    print(f"   goal warm < {GOAL_WARM_S} s: first frame {'met' if warm_first < GOAL_WARM_S else 'NOT met'}"
          f" ({warm_first:.2f} s), first frame after the first step "
          f"{'met' if warm_step < GOAL_WARM_S else 'NOT met'} ({warm_step:.2f} s)")
    if runs["cold"]:
        print(f"   cold - warm (numba compiling instead of loading its cache): "
              f"{min(b for _, b, _ in runs['cold']) - warm_step:.2f} s")
    mdf_found = importlib.util.find_spec("asammdf") is not None
    mdf_loaded = any(m for _, _, m in runs["warm"])
    print(f"   asammdf {'installed' if mdf_found else 'not installed'} here; the run "
          f"{'imported it' if mdf_loaded else 'did not import it'} (hil/_entry.py keeps python-can "
          f"from importing it for a command that names no MDF file)")

    env = dict(base, BENCH_T0=repr(time.time()))
    proc = subprocess.run([sys.executable, "-c", PHASE_CHILD], env=env, capture_output=True,
                          text=True, check=True)
    print("\nwarm start by phase (one run; each phase after the previous one):")
    print(f"   {'phase':56s} {'s':>7s} {'at s':>7s}")
    for line in proc.stdout.splitlines():
        if line.startswith("PHASE "):
            _, d, at, name = line.split(" ", 3)
            print(f"   {name:56s} {float(d):7.3f} {float(at):7.3f}")
    print(f"\nload average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
