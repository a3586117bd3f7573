"""Closed loop speed: the Case 1 lockstep (hil.rig.runner.run_lockstep) and where its time goes.

    python bench/closed_loop.py [--runs N] [--scenario case1] [--top 15]

1. Wall time and real-time factor of ``run_lockstep`` after one warm-up run (numba compiled,
   caches warm), best and median of N runs: the runner's own ``wall_s`` (the tick loop) and the
   whole call (set-up included); interleaved with the same run on python-can's ``virtual`` bus
   (``run_lockstep(bus="virtual")``), the ratio of the two.
2. A wall-clock budget without a profiler: timers wrapped around the entry points of each part
   (plant kernel, codec encode / feed / queries, python-can's virtual bus send / recv, the TCM
   controller, cantools' decode in the runner's tap), each counted exclusive of the parts it calls;
   the rest of the plant and TCM node steps and the runner's loop are what is left.  The timers
   cost about a quarter of a microsecond per call; that overhead is measured and shown.
3. cProfile of one run: the top functions by tottime, and tottime summed per part of the code.
   cProfile charges a fixed cost to every Python call, so it inflates parts made of many small
   calls (python-can, copy, queue) against numba and C code -- read it next to the budget.
4. The same run with the TCM's control cycle frozen after 5 s (``TcmController.update`` returns its
   last outputs; everything else, frames included, runs as before), interleaved with the full run:
   the real-time factor the rest of the loop allows, whatever the control laws cost.
5. The same run with the TCM's friction adaptation on (the default) and off
   (``tcm.adaptation.enabled``), interleaved: what learning the clutches' friction costs.
6. The floor the frames alone set: every frame of one run (captured at the encoders) replayed tick by
   tick with no plant and no TCM, (a) as ready-made bytes through the lockstep bus (a
   :class:`can.Message` built, sent and received per frame), (b) encoded from the same signal values
   by fresh codecs, sent, received and fed to the nodes' receivers (checked bit-exact against the
   run). What is left of the 200x budget after (b) is what plant and TCM together may cost.
"""
from __future__ import annotations

import argparse
import contextlib
import cProfile
import os
import pstats
import shlex
import statistics
import sys
import time
from collections import defaultdict

from frame_floor import capture_frames, replay_bytes, replay_codec   # bench/, beside this script

GOAL_RTF = 200.0
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load() -> str:
    a = os.getloadavg()
    return f"{a[0]:.2f} {a[1]:.2f} {a[2]:.2f}"


class Budget:
    """Exclusive wall time per part, from timers wrapped around entry points."""

    def __init__(self):
        self.t = defaultdict(float)
        self.n = defaultdict(int)
        self._stack = [0.0]
        self._undo = []

    def wrap(self, owner, attr: str, part: str) -> None:
        orig = getattr(owner, attr, None)
        if orig is None:
            print(f"   (no {getattr(owner, '__name__', owner)}.{attr} to time: skipped)")
            return
        stack, t, n, clock = self._stack, self.t, self.n, time.perf_counter

        def timed(*args, **kwargs):
            t0 = clock()
            stack.append(0.0)
            try:
                return orig(*args, **kwargs)
            finally:
                dt = clock() - t0
                t[part] += dt - stack.pop()
                n[part] += 1
                stack[-1] += dt

        timed.__wrapped__ = orig
        setattr(owner, attr, timed)
        self._undo.append((owner, attr, orig))

    def unwrap(self) -> None:
        for owner, attr, orig in reversed(self._undo):
            setattr(owner, attr, orig)
        self._undo.clear()

    def overhead_per_call(self) -> float:
        """Cost of one timed call around a no-op, minus the no-op itself."""
        class Probe:
            @staticmethod
            def f():
                return None
        reps = 200_000
        t0 = time.perf_counter()
        for _ in range(reps):
            Probe.f()
        bare = time.perf_counter() - t0
        probe = Budget()
        probe.wrap(Probe, "f", "probe")
        t0 = time.perf_counter()
        for _ in range(reps):
            Probe.f()
        wrapped = time.perf_counter() - t0
        probe.unwrap()
        return (wrapped - bare) / reps


def install_budget(b: Budget) -> None:
    import can
    import can.interfaces.virtual as virtual
    from cantools.database.can.message import Message as CtMessage

    import dbc.codec
    import plant.node
    import plant.physics
    import tcm.controller
    import tcm.node

    b.wrap(plant.physics.Powertrain, "advance", "plant kernel (numba, Powertrain.advance)")
    b.wrap(dbc.codec.Encoder, "encode", "dbc Encoder.encode")
    b.wrap(dbc.codec.Receiver, "feed", "dbc Receiver.feed")
    for q in ("value", "get", "status"):
        b.wrap(dbc.codec.Receiver, q, "dbc Receiver.value/get/status")
    b.wrap(virtual.VirtualBus, "send", "python-can VirtualBus.send (deepcopy per receiver)")
    b.wrap(can.BusABC, "recv", "python-can BusABC.recv")
    b.wrap(tcm.controller.TcmController, "update", "tcm TcmController.update")
    b.wrap(tcm.node, "read_inputs", "tcm read_inputs (rest)")
    b.wrap(tcm.node.TcmNode, "step", "tcm TcmNode.step (rest: signal dicts, loop)")
    b.wrap(plant.node.PlantNode, "step", "plant PlantNode.step (rest: signals, commands)")
    b.wrap(CtMessage, "decode", "cantools Message.decode (runner's tap)")


PARTS = (  # (label, path fragment) in order: the first match names the part of a function
    ("plant kernel (numba)", "plant/kernel.py"),
    ("plant node / physics", "plant/"),
    ("tcm", "tcm/"),
    ("dbc codec", "dbc/"),
    ("dbc generated codec", "<dbc.fastcodec"),
    ("python-can", "/can/"),
    ("cantools", "/cantools/"),
    ("stdlib copy", "copy.py"),
    ("stdlib copyreg", "copyreg.py"),
    ("stdlib queue / threading", "queue.py"),
    ("stdlib queue / threading", "threading.py"),
    ("hil runner / rig", "hil/"),
    ("numpy", "numpy"),
)


FREEZE_AFTER_S = 5.0


@contextlib.contextmanager
def frozen_tcm_control(after_s: float):
    """TcmController.update returns the outputs it last computed once the drive passes ``after_s``
    (the launch and the first shift ran for real): what the loop costs without the control laws."""
    from tcm.controller import TcmController
    orig = TcmController.update
    last = {}

    def update(self, inp):
        out = last.get(id(self))
        if out is None or inp.t_s < after_s:
            out = last[id(self)] = orig(self, inp)
        return out

    TcmController.update = update
    try:
        yield
    finally:
        TcmController.update = orig


def part_of(filename: str, funcname: str) -> str:
    for label, frag in PARTS:
        if frag in filename:
            return label
    if filename == "~":
        if "deepcopy" in funcname or "__reduce_ex__" in funcname:
            return "stdlib copy"
        if "acquire" in funcname or "release" in funcname or "lock" in funcname:
            return "stdlib queue / threading"
        return "builtins (C calls not attributed above)"
    return "other"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--scenario", default="case1")
    ap.add_argument("--top", type=int, default=15)
    args = ap.parse_args(argv)
    print("command:", shlex.join([os.path.basename(sys.executable), *sys.argv]))
    print(f"load average before: {load()}  (cores: {os.cpu_count()})")

    from hil.rig.runner import run_lockstep
    from hil.rig.scenario import load_scenario

    sc = load_scenario(args.scenario)
    t0 = time.perf_counter()
    run_lockstep(sc)
    t_first = time.perf_counter() - t0

    # ---- 1. wall time ---------------------------------------------------------------------
    loop, whole, loop_virtual = [], [], []
    for _ in range(args.runs):        # interleaved with python-can's virtual bus: the ratio is fair
        t0 = time.perf_counter()
        r = run_lockstep(sc)
        whole.append(time.perf_counter() - t0)
        loop.append(r.wall_s)
        loop_virtual.append(run_lockstep(sc, bus="virtual").wall_s)
    sim = sc.duration_s
    print(f"\n1. {sc.name}: {sim:.0f} s simulated, {r.frames_sent} frames sent, "
          f"{r.frames_received} received, {r.frame_errors} frame errors")
    print(f"   first run in this process (numba from its cache, codec generated): {t_first:.2f} s")
    print(f"   {'':34s} {'best s':>8s} {'median s':>9s} {'x real time':>12s}")
    for label, ts in (("runner wall_s (tick loop)", loop), ("whole run_lockstep call", whole)):
        print(f"   {label:34s} {min(ts):8.3f} {statistics.median(ts):9.3f} "
              f"{sim / min(ts):7.1f} ({sim / statistics.median(ts):5.1f})")
    print(f"   {'same on python-can virtual bus':34s} {min(loop_virtual):8.3f} {statistics.median(loop_virtual):9.3f} "
          f"{sim / min(loop_virtual):7.1f} ({sim / statistics.median(loop_virtual):5.1f})   "
          f"lockstep bus {min(loop_virtual) / min(loop):.2f}x faster")
    rtf = sim / min(loop)
    print(f"   goal >= {GOAL_RTF:.0f}x real time ({sim:.0f} s in < {sim / GOAL_RTF:.2f} s): "
          f"{'met' if rtf >= GOAL_RTF else 'NOT met'} ({rtf:.1f}x, needs {GOAL_RTF / rtf:.1f}x more)")

    # ---- 2. budget ------------------------------------------------------------------------
    print("\n2. wall-clock budget of one run (timers at the entry points, exclusive times)")
    b = Budget()
    install_budget(b)
    try:
        t0 = time.perf_counter()
        rb = run_lockstep(sc)
        total = time.perf_counter() - t0
    finally:
        b.unwrap()
    per_call = b.overhead_per_call()
    calls = sum(b.n.values())
    timed_sum = sum(b.t.values())
    rest = total - timed_sum - calls * per_call
    print(f"   run with timers: {total:.3f} s (tick loop {rb.wall_s:.3f} s); {calls} timed calls, "
          f"~{per_call * 1e6:.2f} us each = {calls * per_call:.3f} s of timer overhead, spread over "
          "the parts")
    print(f"   {'part':54s} {'calls':>7s} {'s':>7s} {'%':>6s} {'us/call':>8s}")
    rows = sorted(b.t.items(), key=lambda kv: -kv[1])
    for part, tt in rows:
        print(f"   {part:54s} {b.n[part]:7d} {tt:7.3f} {100 * tt / total:6.1f} "
              f"{tt / b.n[part] * 1e6:8.2f}")
    print(f"   {'hil runner loop, trace rows, set-up (the rest)':54s} {'':7s} {rest:7.3f} "
          f"{100 * rest / total:6.1f}")
    print(f"   {'timer overhead':54s} {'':7s} {calls * per_call:7.3f} "
          f"{100 * calls * per_call / total:6.1f}")
    rooms = defaultdict(float)
    for part, tt in rows:
        rooms[part.split()[0]] += tt
    rooms["hil"] += rest
    print("   by room: " + ", ".join(f"{room} {100 * tt / total:.0f} %"
                                     for room, tt in sorted(rooms.items(), key=lambda kv: -kv[1])))

    # ---- 3. cProfile ----------------------------------------------------------------------
    prof = cProfile.Profile()
    prof.enable()
    rp = run_lockstep(sc)
    prof.disable()
    st = pstats.Stats(prof)
    total_tt = sum(v[2] for v in st.stats.values())
    print(f"\n3. cProfile of one run: {total_tt:.2f} s of tottime (tick loop {rp.wall_s:.2f} s "
          f"under the profiler)")
    print(f"   top {args.top} by tottime:")
    print(f"   {'ncalls':>9s} {'tottime':>8s} {'%':>6s} {'cumtime':>8s}  function")
    top = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:args.top]
    for (fname, line, func), (cc, nc, tt, ct, _) in top:
        short = fname
        for cut in ("site-packages/", f"{ROOT}/", "lib/python3.11/"):
            if cut in short:
                short = short.split(cut, 1)[1]
        print(f"   {nc:9d} {tt:8.3f} {100 * tt / total_tt:6.1f} {ct:8.3f}  {short}:{line}({func})")
    by_part = defaultdict(float)
    for (fname, _, func), (_, _, tt, _, callers) in st.stats.items():
        if fname == "~" and callers:    # a C function: charge it to the code that called it
            edge_total = sum(edge[2] for edge in callers.values()) or 1.0
            for (cfile, _, cfunc), edge in callers.items():
                by_part[part_of(cfile, cfunc)] += tt * edge[2] / edge_total
        else:
            by_part[part_of(fname, func)] += tt
    print("   tottime per part of the code (C functions charged to their callers):")
    for part, tt in sorted(by_part.items(), key=lambda kv: -kv[1]):
        print(f"   {part:44s} {tt:7.3f} s {100 * tt / total_tt:6.1f} %")

    # ---- 4. the loop without the TCM's control ----------------------------------------------
    full, frozen = [], []
    for _ in range(args.runs):       # interleaved: the same machine state for both
        full.append(run_lockstep(sc).wall_s)
        with frozen_tcm_control(FREEZE_AFTER_S):
            frozen.append(run_lockstep(sc).wall_s)
    print(f"\n4. what the rest of the loop costs: the TCM's control cycle (TcmController.update) "
          f"frozen after {FREEZE_AFTER_S:g} s")
    print("   (it returns its last outputs: the frames are still built, encoded, sent, received and decoded;")
    print("   the drive itself is then meaningless, only its cost counts)")
    print(f"   {'full loop':34s} {min(full):8.3f} s  {sim / min(full):7.1f}x real time")
    print(f"   {'control cycle frozen':34s} {min(frozen):8.3f} s  {sim / min(frozen):7.1f}x real time   "
          f"(the control cycle: {100 * (1 - min(frozen) / min(full)):.0f} % of the loop)")

    # ---- 5. the friction adaptation -------------------------------------------------------
    from tcm.calibration import load_calibration
    cal_on, cal_off = load_calibration(), load_calibration({"adaptation.enabled": "false"})
    on, off = [], []
    for _ in range(args.runs):
        on.append(run_lockstep(sc, cal=cal_on).wall_s)
        off.append(run_lockstep(sc, cal=cal_off).wall_s)
    print("\n5. the TCM's friction adaptation (tcm.adaptation.enabled), interleaved")
    print(f"   {'adaptation on (default)':34s} {min(on):8.3f} s  {sim / min(on):7.1f}x real time")
    print(f"   {'adaptation off':34s} {min(off):8.3f} s  {sim / min(off):7.1f}x real time   "
          f"(on / off: {min(on) / min(off):.3f})")

    # ---- 6. the floor the frames set --------------------------------------------------------
    ticks = capture_frames(sc)
    n_frames = sum(len(t) for t in ticks)
    replay_bytes(ticks), replay_codec(ticks)          # warm
    fa, fb, fl = [], [], []
    for _ in range(args.runs):
        fa.append(replay_bytes(ticks))
        fb.append(replay_codec(ticks))
        fl.append(run_lockstep(sc).wall_s)
    budget = sim / GOAL_RTF
    print(f"\n6. the floor the frames alone set: the run's {n_frames} frames replayed with no plant and "
          "no TCM, interleaved")
    print(f"   {'(a) bytes through the lockstep bus':34s} {min(fa):8.3f} s  {sim / min(fa):7.1f}x real time")
    print(f"   {'(b) encoded, sent, received, fed':34s} {min(fb):8.3f} s  {sim / min(fb):7.1f}x real time"
          "   (bit-exact with the run)")
    print(f"   {'full loop':34s} {min(fl):8.3f} s  {sim / min(fl):7.1f}x real time")
    print(f"   of the {budget:.2f} s a 200x run may take, the bus takes {100 * min(fa) / budget:.0f} %, "
          f"bus + codec {100 * min(fb) / budget:.0f} %; plant + TCM cost {min(fl) - min(fb):.3f} s "
          f"now and would have {max(budget - min(fb), 0.0):.3f} s")
    print(f"\nload average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
