"""What a tick's work costs after the process slept: the real-time loop's headroom.

    python bench/wake.py [--scenario case1] [--seconds 40] [--block 50]

The real-time nodes sleep most of each 10 ms tick, wake ``lead_s`` (``hil.rig.rt_clock.LEAD_S``, 3 ms) before the release,
step, and send at the release. Whether they make it depends on what a step costs *after a sleep*,
which is not what the lockstep loop (steps back to back, caches warm) measures.

One lockstep drive (plant + TCM + every frame through the lockstep bus, as ``bench/closed_loop.py``)
is run tick by tick; before each tick the loop waits, in turn:

- ``none``: nothing (the lockstep loop as it is),
- ``sleep``: ``time.sleep`` for the rest of a 10 ms tick (what the rig's Ticker does until its
  last SPIN_S),
- ``spin``: the same time spinning on the clock (the core stays busy),
- ``sleep, idle polling``: ``sleep`` while this process holds ``/dev/cpu_dma_latency`` at 0 (the
  rig's ``--idle-poll``: the CPUs poll instead of entering idle states). Only where the device is
  writable (root).

The waits take turns in blocks of ``--block`` ticks, so the same drive, the same code paths and
the same machine load meet all of them, and each tick follows a tick of its own kind. Printed per
wait: the tick's work (median, p90, p99, max), its median's ratio to ``none``, and how many ticks
took longer than 1 ms and than the rig's lead (``hil.rig.rt_clock.LEAD_S``, 3 ms): each would be an
overrun in real time with that lead, even with the wake on time.

On the shared 2-vCPU VM this was written on, the ``sleep`` row is 4-6x ``none`` in every run; the
``spin`` and idle-polling rows vary from run to run (1.2x to 4.6x): the host's other tenants, not
ours to control.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.rig.realtime import TICK_S, RtOptions  # noqa: E402
from hil.rig.runner import LockstepSession  # noqa: E402
from hil.rig.scenario import load_scenario  # noqa: E402

WAITS = ("none", "sleep", "spin", "poll")
WHAT = {"none": "nothing (lockstep, back to back)", "sleep": "slept the rest of a 10 ms tick",
        "spin": "spun the rest of a 10 ms tick", "poll": "slept it, CPUs idle-polling"}
QOS_DEVICE = "/dev/cpu_dma_latency"


class IdlePolling:
    """Hold a PM QoS request of 0 us while open (as hil.rig.rt_clock.realtime_setup does for a run)."""

    def __init__(self) -> None:
        self.fd: int | None = None

    def hold(self, on: bool) -> None:
        if on and self.fd is None:
            self.fd = os.open(QOS_DEVICE, os.O_WRONLY)
            os.write(self.fd, (0).to_bytes(4, sys.byteorder))
        elif not on and self.fd is not None:
            os.close(self.fd)
            self.fd = None


def idle_polling_available() -> bool:
    return os.access(QOS_DEVICE, os.W_OK)


def _spin(s: float) -> None:
    end = time.perf_counter() + s
    while time.perf_counter() < end:
        pass


def measure(scenario_name: str, seconds: float, block: int, waits=WAITS) -> dict[str, list[float]]:
    sc = load_scenario(scenario_name)
    sc = dataclasses.replace(sc, duration_s=min(seconds, sc.duration_s))
    costs: dict[str, list[float]] = {w: [] for w in waits}
    clock = time.perf_counter
    qos = IdlePolling()
    session = LockstepSession(sc)
    try:
        for _ in range(20):                    # code paths and codec warm before the first timed tick
            session.step()
        k = 0
        while True:
            wait = waits[(k // block) % len(waits)]
            qos.hold(wait == "poll")
            if wait in ("sleep", "poll"):
                time.sleep(TICK_S - 0.0002)
            elif wait == "spin":
                _spin(TICK_S - 0.0002)
            t0 = clock()
            if not session.step():
                break
            costs[wait].append(clock() - t0)
            k += 1
    finally:
        qos.hold(False)
        session.close()
    return costs


def _pct(xs: list[float], q: float) -> float:
    ys = sorted(xs)
    return ys[min(len(ys) - 1, int(q * len(ys)))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--scenario", default="case1")
    ap.add_argument("--seconds", type=float, default=40.0, help="simulated seconds (the waits take turns)")
    ap.add_argument("--block", type=int, default=50, help="ticks in a row with the same wait")
    a = ap.parse_args(argv)
    waits = WAITS if idle_polling_available() else WAITS[:-1]
    lead_s = RtOptions().lead_s
    load0 = os.getloadavg()
    print(f"command: python bench/wake.py {' '.join(argv if argv is not None else sys.argv[1:])}".rstrip())
    print(f"load average before: {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}  (cores: {os.cpu_count()})")
    if len(waits) < len(WAITS):
        print(f"   ({QOS_DEVICE} not writable here: no idle-polling row)")
    costs = measure(a.scenario, a.seconds, a.block, waits)
    base = _pct(costs["none"], 0.5)
    print(f"\n{a.scenario}, {a.seconds:g} s simulated, blocks of {a.block} ticks; one tick's work "
          f"(plant + TCM + bus + trace), by what the loop did before it")
    limits = sorted({0.001, lead_s})           # the old 1 ms lead beside the rig's
    print(f"   {'before the tick':<34} {'ticks':>5} {'p50 us':>7} {'p90 us':>7} {'p99 us':>7} {'max us':>7}"
          f" {'p50/none':>8}" + "".join(f" {f'> {x * 1e3:g} ms':>7}" for x in limits))
    for w in waits:
        xs = costs[w]
        print(f"   {WHAT[w]:<34} {len(xs):>5} {1e6 * _pct(xs, 0.5):7.0f} {1e6 * _pct(xs, 0.9):7.0f} "
              f"{1e6 * _pct(xs, 0.99):7.0f} {1e6 * max(xs):7.0f} {_pct(xs, 0.5) / base:7.2f}x"
              + "".join(f" {sum(x > lim for x in xs):>7}" for lim in limits))
    print(f"   (> N ms: ticks whose work took longer than a lead of N ms, each an overrun in real time;"
          f" the rig's lead is {lead_s * 1e3:g} ms)")
    load1 = os.getloadavg()
    print(f"load average after: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
