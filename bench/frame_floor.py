"""The floor the frames alone set (section 6 of bench/closed_loop.py).

Every frame of one lockstep run is captured at the encoders, then replayed tick by tick with no
plant and no TCM: (a) as ready-made bytes through the lockstep bus (a :class:`can.Message` built,
sent and received per frame), (b) encoded from the same signal values by fresh codecs, sent,
received and fed to the nodes' receivers, checked bit-exact against the run (a mismatch exits
non-zero). What is left of a real-time budget after (b) is what plant and TCM together may cost.
"""
from __future__ import annotations

import time


def capture_frames(sc) -> list[list[tuple]]:
    """Every frame one run encodes, by tick: (message, signals, timestamp_s, arbitration_id, data)."""
    from dbc.codec import Encoder
    from hil.rig.runner import TICK_S, run_lockstep

    frames: list[tuple] = []
    orig = Encoder.encode

    def encode(self, message, signals, timestamp_s):
        m = orig(self, message, signals, timestamp_s)
        frames.append((message, dict(signals), timestamp_s, m.arbitration_id, bytes(m.data)))
        return m

    Encoder.encode = encode
    try:
        run_lockstep(sc)
    finally:
        Encoder.encode = orig
    ticks: list[list[tuple]] = [[] for _ in range(int(round(sc.duration_s / TICK_S)) + 1)]
    for f in frames:
        ticks[min(int(round(f[2] / TICK_S)), len(ticks) - 1)].append(f)
    return ticks


def replay_bytes(ticks) -> float:
    """(a): the captured bytes as frames through three lockstep buses, as the runner wires them."""
    import can

    from hil.rig.lockstep_bus import LockstepBus

    buses = [LockstepBus(channel="bench-floor-a") for _ in range(3)]
    plant_bus, tcm_bus, tap = buses
    Message = can.Message
    t0 = time.perf_counter()
    for tick in ticks:
        for d in (plant_bus.drain(), tcm_bus.drain(), tap.drain()):
            for _ in d:
                pass
        for name, _, ts, fid, data in tick:
            (tcm_bus if name.startswith("TCM_") else plant_bus).send(
                Message(timestamp=ts, arbitration_id=fid, is_extended_id=False, dlc=len(data),
                        data=bytearray(data)))
    wall = time.perf_counter() - t0
    for b in buses:
        b.shutdown()
    return wall


def replay_codec(ticks) -> float:
    """(b): the captured signal values encoded by fresh codecs, sent, received and fed."""
    from dbc.codec import Encoder, Receiver, load_database
    from hil.rig.lockstep_bus import LockstepBus
    from hil.rig.runner import TICK_S
    from plant.node import RX_MESSAGES as PLANT_RX
    from tcm.inputs import RX_MESSAGES as TCM_RX

    db = load_database()
    enc_plant, enc_tcm = Encoder(db), Encoder(db)
    rx_plant, rx_tcm = Receiver(db, messages=PLANT_RX), Receiver(db, messages=TCM_RX)
    monitor = Receiver(db, messages=("TCM_Status",))
    status_id = db.get_message_by_name("TCM_Status").frame_id
    buses = [LockstepBus(channel="bench-floor-b") for _ in range(3)]
    plant_bus, tcm_bus, tap = buses
    sent = []
    t0 = time.perf_counter()
    for k, tick in enumerate(ticks):
        now = k * TICK_S
        for f in plant_bus.drain():
            rx_plant.feed(f, now)
        for f in tcm_bus.drain():
            rx_tcm.feed(f, now)
        for f in tap.drain():
            if f.arbitration_id == status_id:
                monitor.feed(f, now)
        for name, signals, ts, _, _ in tick:
            if name.startswith("TCM_"):
                m = enc_tcm.encode(name, signals, ts)
                tcm_bus.send(m)
            else:
                m = enc_plant.encode(name, signals, ts)
                plant_bus.send(m)
            sent.append(m)
    wall = time.perf_counter() - t0
    for b in buses:
        b.shutdown()
    want = [f[4] for tick in ticks for f in tick]
    got = [bytes(m.data) for m in sent]
    bad = sum(a != b for a, b in zip(want, got)) + abs(len(want) - len(got))
    errors = sum(rx_plant.errors.values()) + sum(rx_tcm.errors.values())
    if bad or errors:
        raise SystemExit(f"replayed frames differ from the run: {bad} payloads, {errors} receive errors")
    return wall
