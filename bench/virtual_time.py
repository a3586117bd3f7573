"""Virtual-time figures: Case 1 with a TCM process in lockstep over udp_multicast (private netns).

    python bench/virtual_time.py              # idle machine, then with a busy loop on every core
    python bench/virtual_time.py --no-hog     # idle only
    python bench/virtual_time.py --scenario case2

Side by side in one run (the machine is shared and noisy: read the ratios, not the absolutes):

- ``lockstep``: our TCM in the rig's process (no bus between them), the reference;
- ``vt ours``: our TCM as a process (``dct-hil run --virtual-time``): real-time factor, wall per
  tick (p50, p99, max) and where a tick goes (the rig: plant step, sending its frames and the clock,
  awaiting the ack; our TCM: its step, sending);
- ``vt floor``: the transport alone: a responder that answers each clock with 3 frames and the ack,
  no control (what the bus and python-can cost).

It also prints what a real 500 kbit/s can0 allows: the bits a tick puts on the wire (the frames of
the drive's log, worst-case stuffing, ``hil.logs.busload``) over the bit rate.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.logs.busload import DEFAULT_BITRATE, frame_bits  # noqa: E402
from hil.rig.buses import netns_argv, netns_available  # noqa: E402
from hil.rig.runner import run_lockstep  # noqa: E402
from hil.rig.scenario import load_scenario  # noqa: E402

PY = sys.executable

FLOOR = r'''
import os, sys
from dbc import Encoder, load_database
from hil.rig.buses import NodeBus, bus_settings
from hil.rig.virtual_time import CLOCK_ID, tick_of
bus = NodeBus(bus_settings(os.environ["CAN_INTERFACE"], os.environ["CAN_CHANNEL"]), "tcm")
enc = Encoder(load_database())
sig = {"TCM_ClutchCmd": {}, "TCM_TorqueRequest": {}, "TCM_Status": {}}
last = -1
while True:
    m = bus.recv(5.0)
    if m is None:
        sys.exit(0)
    n = tick_of(m) if m.arbitration_id == CLOCK_ID else None
    if n is None or n <= last:
        continue
    last = n
    for name, s in sig.items():
        bus.send(enc.encode(name, s, 0.0))
    bus.send(enc.encode("TCM_SimAck", {"SimTickAck": last}, 0.0))
'''


def _hog(stop_at: float) -> None:
    while time.time() < stop_at:
        pass


def vt_run(scenario: str, out: Path, tcm_command: str | None = None) -> dict:
    argv = [PY, "-m", "hil", "run", scenario, "--virtual-time", "-i", "udp_multicast", "--out", str(out),
            "--tcm-timeout", "60"]
    if tcm_command:
        argv += ["--tcm-command", tcm_command]
    r = subprocess.run(netns_argv(argv), capture_output=True, text=True, cwd=ROOT, timeout=900)
    if r.returncode != 0:
        raise SystemExit(f"run failed:\n{r.stderr[-3000:]}")
    s = json.loads((out / "summary.json").read_text())
    return s


def row(name: str, s: dict) -> str:
    vt = s["virtual_time"]
    w = vt["wall_per_tick_ms"]
    rig = vt["wall_split_ms"]
    tcm = vt.get("tcm_split_ms") or {}
    where = (f"rig: plant {rig['plant_step']:.3f} send {rig['send']:.3f} await-ack {rig['await_ack']:.3f} ms"
             + (f"; tcm: step {tcm['tcm_step']:.3f} send {tcm['send']:.3f} ms" if tcm else ""))
    return (f"{name:10s} {vt['realtime_factor']:6.1f}x  tick p50 {w['p50']:.3f} p99 {w['p99']:.3f} max {w['max']:.1f} ms"
            f"  acks missed {len(vt['acks_missed'])}  | {where}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="case1")
    ap.add_argument("--no-hog", action="store_true", help="skip the runs with a busy loop on every core")
    args = ap.parse_args()
    why = netns_available()
    if why:
        print(f"udp_multicast runs only in a private network namespace: {why}")
        return 2
    tmp = Path(tempfile.mkdtemp(prefix="bench-vt-"))
    floor_py = tmp / "floor.py"
    floor_py.write_text(FLOOR, encoding="utf-8")
    scn = load_scenario(args.scenario)
    run_lockstep(scn)                   # the first run in a process loads numba's cache: not timed
    t = time.perf_counter()
    ls = run_lockstep(scn)
    ls_wall = time.perf_counter() - t
    sim_s = float(ls.trace["t_s"][-1])
    print(f"{args.scenario}: {sim_s:.1f} s simulated; load average {os.getloadavg()[0]:.2f}; {os.cpu_count()} CPUs")
    print(f"{'lockstep':10s} {sim_s / ls_wall:6.1f}x  (our TCM in the rig's process, no bus)")
    results = {}
    loads = [("idle", 0)] + ([] if args.no_hog else [("hog", os.cpu_count() or 2)])
    for label, n_hog in loads:
        hogs = []
        if n_hog:
            stop_at = time.time() + 600
            hogs = [multiprocessing.Process(target=_hog, args=(stop_at,), daemon=True) for _ in range(n_hog)]
            for h in hogs:
                h.start()
        try:
            ours = vt_run(args.scenario, tmp / f"ours-{label}")
            floor = vt_run(args.scenario, tmp / f"floor-{label}", f"{PY} {floor_py}")
        finally:
            for h in hogs:
                h.terminate()
        print(f"-- {label}" + (f" (a busy loop on each of {n_hog} cores)" if n_hog else ""))
        print(row("vt ours", ours))
        print(row("vt floor", floor))
        results[label] = {"ours": ours["virtual_time"], "floor": floor["virtual_time"]}
        same = [(x["from_gear"], x["to_gear"]) for x in ours["shifts"]] == \
            [(x["from_gear"], x["to_gear"]) for x in (s for s in ls_summary_shifts(ls))]
        print(f"   shifts as in lockstep: {same}")
    log = (tmp / "ours-idle" / "can.log").read_text().splitlines()
    ticks = results["idle"]["ours"]["ticks"]
    bits = len(log) * frame_bits(8) / ticks
    cap = DEFAULT_BITRATE * 0.01 / bits
    print(f"on a real {DEFAULT_BITRATE // 1000} kbit/s bus: {len(log) / ticks:.1f} frames a tick, {bits:.0f} bits "
          f"(worst-case stuffing) = {1e3 * bits / DEFAULT_BITRATE:.2f} ms of bus a tick: at most {cap:.1f}x real time "
          "before any latency")
    (tmp / "results.json").write_text(json.dumps(results, indent=1), encoding="utf-8")
    print(f"results in {tmp}/results.json")
    return 0


def ls_summary_shifts(result) -> list:
    from hil.testing.metrics import summarize
    return summarize(result.trace)["shifts"]


if __name__ == "__main__":
    sys.exit(main())
