"""Log decode speed: a whole CAN log to signal columns (hil.logs.decode.decode_frames, vectorized per
message id with numpy) against cantools decoding the same frames one by one.

    python bench/decode.py [--frames 1000000] [--reps 3] [--baseline 100000]

The log is the committed reference drive ``tests/data/reference/ref_downshifts.log.gz`` (our own
closed loop, candump -L), repeated to ``--frames`` frames.  Printed, measured in this run:

* reading the file into arrays (``hil.logs.io.read_frames``: our candump parser), frames/s;
* ``decode_frames``: every frame checked (data frame, id, DLC, CRC, alive counter, raw range) and
  every signal of every message extracted, best and median of ``--reps``;
* cantools: ``Message.decode(data)`` (its defaults: scaling, choices) of each frame, looked up by
  id -- no checks at all -- on the first ``--baseline`` frames, as frames/s;
* the ratio of the two, and the goal (>= 1e6 frames/s).

Before timing, the columns of the first ``--baseline`` frames are checked against cantools' values,
signal by signal: the same numbers.
"""
from __future__ import annotations

import argparse
import os
import shlex
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dbc import load_database  # noqa: E402
from hil.logs.decode import decode_frames  # noqa: E402
from hil.logs.io import read_frames  # noqa: E402

LOG = ROOT / "tests" / "data" / "reference" / "ref_downshifts.log.gz"
GOAL_FRAMES_S = 1e6


def load() -> str:
    a = os.getloadavg()
    return f"{a[0]:.2f} {a[1]:.2f} {a[2]:.2f}"


def cantools_decode(db, frames, n: int) -> list[dict]:
    by_id = {m.frame_id: m for m in db.messages}
    out = []
    for i in range(n):
        msg = by_id[int(frames.can_id[i])]
        out.append(msg.decode(bytes(frames.data[i, :frames.length[i]])))
    return out


def check_against_cantools(db, frames, res, n: int) -> int:
    """Every decoded value of the first n frames equals cantools' (choices as numbers)."""
    by_id = {m.frame_id: m for m in db.messages}
    checked = 0
    for dm in res.messages.values():
        msg = by_id[dm.frame_id]
        rows = np.flatnonzero(dm.index < n)
        for r in rows:
            i = int(dm.index[r])
            ref = msg.decode(bytes(frames.data[i, :frames.length[i]]), decode_choices=False)
            for sig, col in dm.phys.items():
                assert col[r] == ref[sig], (dm.name, sig, i, col[r], ref[sig])
                checked += 1
    return checked


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--baseline", type=int, default=100_000, help="frames cantools decodes")
    args = ap.parse_args(argv)
    print("command:", shlex.join([os.path.basename(sys.executable), *sys.argv]))
    print(f"load average before: {load()}  (cores: {os.cpu_count()})")
    db = load_database()

    t0 = time.perf_counter()
    src = read_frames(LOG)
    t_read = time.perf_counter() - t0
    reps = int(np.ceil(args.frames / len(src)))
    big = src.select(np.tile(np.arange(len(src)), reps)[:args.frames])
    n_base = min(args.baseline, len(big))

    res = decode_frames(big.select(np.arange(n_base)))           # warm-up, and the check
    assert res.n_rejected == 0, res.rejected
    checked = check_against_cantools(db, big, res, n_base)

    ours, theirs = [], []
    for _ in range(args.reps):                                     # interleaved
        t0 = time.perf_counter()
        r = decode_frames(big)
        ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        cantools_decode(db, big, n_base)
        theirs.append(time.perf_counter() - t0)
    assert r.n_decoded == len(big) and r.n_rejected == 0

    rate = len(big) / min(ours)
    rate_ct = n_base / min(theirs)
    print(f"\n{LOG.name}: {len(src)} frames read in {t_read:.3f} s ({len(src) / t_read:,.0f} frames/s, "
          "hil.logs.io.read_frames)")
    print(f"checked against cantools first: {checked} values of the first {n_base} frames, all equal")
    print(f"\n   {'':40s} {'frames':>9s} {'best s':>8s} {'median s':>9s} {'frames/s':>12s}")
    print(f"   {'decode_frames (every check, all signals)':40s} {len(big):9d} {min(ours):8.3f} "
          f"{statistics.median(ours):9.3f} {rate:12,.0f}")
    print(f"   {'cantools Message.decode, one by one':40s} {n_base:9d} {min(theirs):8.3f} "
          f"{statistics.median(theirs):9.3f} {rate_ct:12,.0f}")
    print(f"   ratio: {rate / rate_ct:.1f}x cantools")
    print(f"   goal >= {GOAL_FRAMES_S:,.0f} frames/s: {'met' if rate >= GOAL_FRAMES_S else 'NOT met'} "
          f"({rate:,.0f})")
    print(f"load average after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
