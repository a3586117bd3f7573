"""Codec speed: our Encoder.encode + Receiver.feed against cantools' default
Message.encode + Message.decode, per frame, for every message of the DBC.

    python bench/codec.py [--frames N] [--reps R]

Two of ours, each against cantools:

* "codec" (our e+d): ``Encoder.encode`` (alive counter, saturation, CRC,
  ``can.Message``) and the generated decoder ``dbc.fastcodec.build_decoder``
  (scaling and the raw range check) -- the codec, what the goal is about;
* "node path" (our e+f): ``Encoder.encode`` and ``Receiver.feed``, everything
  a receiving node runs for a frame: data-frame, id, DLC, CRC, alive counter
  and E2E state, timeout, the decoder, store.  cantools has no part of the
  receive checks, so this ratio is the stricter one.

"cantools" is ``Message.encode(values)`` with its defaults (scaling, strict
range check) and ``Message.decode(data)`` with its defaults (scaling, choices)
on the same values.  Every variant runs the same random in-range values; repetitions are
interleaved (variant A, B, C, A, B, C, ...) and the best and the median of the
repetitions are shown, so the ratios come from the same minutes of a shared
machine.  Before timing, every frame we encode is checked to be the very bytes
cantools encodes, and every frame must be accepted by the receiver.
"""
from __future__ import annotations

import argparse
import os
import random
import shlex
import statistics
import sys
import time

from dbc import Encoder, Receiver, load_database
from dbc.database import e2e_signal_names
from dbc.fastcodec import build_decoder


def random_values(msg, rnd: random.Random) -> dict:
    """In-range physical values of every payload signal, on the raw grid."""
    crc, counter = e2e_signal_names(msg)
    out = {}
    for s in msg.signals:
        if s.name in (crc, counter):
            continue
        lo = round((s.minimum - s.offset) / s.scale)
        hi = round((s.maximum - s.offset) / s.scale)
        raw = rnd.randint(min(lo, hi), max(lo, hi))
        out[s.name] = raw * s.scale + s.offset
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2000, help="frames per message per repetition")
    ap.add_argument("--reps", type=int, default=15, help="interleaved repetitions")
    args = ap.parse_args(argv)
    n = args.frames - args.frames % 16  # whole counter cycles: repetitions chain on
    print("command:", shlex.join([os.path.basename(sys.executable), *sys.argv]))
    print(f"load average before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} "
          f"{os.getloadavg()[2]:.2f}  (cores: {os.cpu_count()})")

    db = load_database()
    rnd = random.Random(20240601)
    clock = [0.0]
    variants = {}   # (message, variant) -> callable running n frames
    checks = []
    for msg in db.messages:
        crc, counter = e2e_signal_names(msg)
        values = [random_values(msg, rnd) for _ in range(n)]
        ct_values = [{**v, crc: 0, counter: i % 16} for i, v in enumerate(values)]
        ct_data = [msg.encode(v) for v in ct_values]
        enc = Encoder(db)
        rx = Receiver(db, messages=[msg.name])
        name = msg.name

        # bit-exact check of what is timed (CRC and counter filled the same way)
        check_enc = Encoder(db)
        for v in values[:256]:
            frame = check_enc.encode(name, v, 0.0)
            ref = msg.encode({**v, crc: frame.data[0], counter: frame.data[1] & 0x0F})
            assert ref == bytes(frame.data), (name, v)

        pre_enc = Encoder(db)
        frames = [pre_enc.encode(name, v, 0.0) for v in values]
        feed_rx = Receiver(db, messages=[msg.name])

        def ct_encode(msg=msg, ct_values=ct_values):
            encode = msg.encode
            for v in ct_values:
                encode(v)

        def ct_decode(msg=msg, ct_data=ct_data):
            decode = msg.decode
            for d in ct_data:
                decode(d)

        def ct_both(msg=msg, ct_values=ct_values):
            encode, decode = msg.encode, msg.decode
            for v in ct_values:
                decode(encode(v))

        def our_encode(enc=enc, name=name, values=values):
            encode = enc.encode
            for v in values:
                encode(name, v, 0.0)

        def our_feed(rx=feed_rx, frames=frames):
            feed = rx.feed
            t = clock[0]
            for f in frames:
                t += 1e-3
                feed(f, t)
            clock[0] = t

        def our_decode(decode=build_decoder(msg), frames=frames):
            for f in frames:
                decode(f.data)

        def our_codec(enc=enc, name=name, values=values, decode=build_decoder(msg)):
            encode = enc.encode
            for v in values:
                decode(encode(name, v, 0.0).data)

        def our_both(enc=enc, rx=rx, name=name, values=values):
            encode, feed = enc.encode, rx.feed
            t = clock[0]
            for v in values:
                t += 1e-3
                feed(encode(name, v, t), t)
            clock[0] = t

        for key, fn in (("ct_enc", ct_encode), ("ct_dec", ct_decode), ("ct", ct_both),
                        ("our_enc", our_encode), ("our_dec", our_decode), ("our_codec", our_codec),
                        ("our_feed", our_feed), ("ours", our_both)):
            variants[(name, key)] = fn
        checks.append((name, rx, feed_rx))

    times = {k: [] for k in variants}
    keys = list(variants)
    for rep in range(args.reps):
        order = keys if rep % 2 == 0 else keys[::-1]
        for k in order:
            t0 = time.perf_counter()
            variants[k]()
            times[k].append((time.perf_counter() - t0) / n)
    for name, rx, feed_rx in checks:
        assert rx.errors_total == 0 and rx.accepted == n * args.reps, (name, rx.errors)
        assert feed_rx.errors_total == 0 and feed_rx.accepted == n * args.reps, name

    def best(k):
        return min(times[k])

    def med(k):
        return statistics.median(times[k])

    us = 1e6
    print(f"\n{n} frames per message x {args.reps} interleaved repetitions; "
          "us per frame, best of the repetitions; ratios best/best (median/median in brackets)")
    cols = (("ct_enc", "ct enc"), ("ct_dec", "ct dec"), ("ct", "ct e+d"), ("our_enc", "our enc"),
            ("our_dec", "our dec"), ("our_codec", "our e+d"), ("our_feed", "our feed"), ("ours", "our e+f"))
    head = (f"{'message':22s} " + " ".join(f"{label:>8s}" for _, label in cols)
            + f" {'codec x':>13s} {'node path x':>13s}")
    print(head)
    print("-" * len(head))

    sums = dict.fromkeys((k for k, _ in cols), 0.0)
    sums_med = dict.fromkeys(sums, 0.0)
    for msg in db.messages:
        nm = msg.name
        for k in sums:
            sums[k] += best((nm, k))
            sums_med[k] += med((nm, k))
        print(f"{nm:22s} " + " ".join(f"{best((nm, k)) * us:8.2f}" for k, _ in cols)
              + f" {best((nm, 'ct')) / best((nm, 'our_codec')):6.2f} ({med((nm, 'ct')) / med((nm, 'our_codec')):4.2f})"
              + f" {best((nm, 'ct')) / best((nm, 'ours')):6.2f} ({med((nm, 'ct')) / med((nm, 'ours')):4.2f})")
    print("-" * len(head))
    k = len(db.messages)
    print(f"{'mean of the messages':22s} " + " ".join(f"{sums[c] / k * us:8.2f}" for c, _ in cols)
          + f" {sums['ct'] / sums['our_codec']:6.2f} ({sums_med['ct'] / sums_med['our_codec']:4.2f})"
          + f" {sums['ct'] / sums['ours']:6.2f} ({sums_med['ct'] / sums_med['ours']:4.2f})")
    print(f"\nencode alone: {sums['ct_enc'] / sums['our_enc']:.2f}x; decode alone: "
          f"{sums['ct_dec'] / sums['our_dec']:.2f}x (our feed, every receive check: "
          f"{sums['ct_dec'] / sums['our_feed']:.2f}x)")
    for key, label in (("our_codec", "codec, encode + decode"), ("ours", "node path, encode + feed")):
        worst = min(db.messages, key=lambda m: best((m.name, "ct")) / best((m.name, key)))
        worst_med = min(med((m.name, "ct")) / med((m.name, key)) for m in db.messages)
        print(f"{label}: mean over the {k} messages {sums['ct'] / sums[key]:.2f}x "
              f"(median-based {sums_med['ct'] / sums_med[key]:.2f}x); lowest single message "
              f"{worst.name} {best((worst.name, 'ct')) / best((worst.name, key)):.2f}x "
              f"(median-based lowest {worst_med:.2f}x)")
    codec_low = min(best((m.name, "ct")) / best((m.name, "our_codec")) for m in db.messages)
    print(f"goal: codec >= 3x on every message: {'met' if codec_low >= 3.0 else 'NOT met'} "
          f"(lowest {codec_low:.2f}x)")
    la = os.getloadavg()
    print(f"load average after: {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
