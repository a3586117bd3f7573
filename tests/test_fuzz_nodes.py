"""Fuzz the frame handling of both nodes: PlantNode.step and TcmNode.step under hostile buses.

tests/test_codec.py fuzzes dbc.Receiver.feed on its own against a reference model; here the
whole node is driven tick by tick (10 ms, sometimes a missed tick or a few silent ones) with up
to a few hundred frames per tick: random ids (every DBC id, unknown, extended, remote, error, CAN FD), random DLC 0..8 and
data, frames of dbc.Encoder with random signal values (out of range, NaN, inf, huge ints) and so
valid CRCs and counters, raw payloads sealed with a valid CRC and counter, and replays with a
valid CRC but a stale or jumping counter.  After every tick:

* nothing escaped ``step``; it returned a list of ``can.Message`` with the node's TX ids, 11-bit
  data frames of 8 bytes stamped ``now_s``, a correct CRC (dbc.frame_crc) and an alive counter
  that advanced by one per message;
* every output frame decodes with cantools, every value inside its DBC [minimum, maximum];
* the node's own outputs are finite and inside the DBC ranges before the encoder could clip
  them (the TCM's clutch force set-points and all it sends; the plant's state, what it sends and
  the set-points it applies);
* the receiver's counts add up: frames fed = accepted + rejected (per kind) + ignored, and the
  node counted every frame it was given;
* time advanced: the plant integrated up to ``now_s``, the TCM read its inputs at ``now_s``.

The CI part feeds >= 10^5 frames to each node; the ``slow`` tests >= 10^6.  Hypothesis runs
derandomized with no example database, so CI is reproducible.

Also: a recorded clean closed-loop run fed to a TCM with garbage interleaved (frames that no
receiver may accept) leaves that TCM reading what a TCM fed only the clean run reads: exactly,
tick by tick, for foreign frames and sparse corrupt copies; never a wrong value, and everything
back once the bus is clean, for dense corrupt copies (which an E2E state machine may distrust).
"""
from __future__ import annotations

import collections
import functools
import math
import random

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc import ERROR_KINDS, Encoder, frame_crc, load_database
from dbc.enums import Lever
from hil.rig.runner import run_lockstep
from hil.rig.scenario import load_scenario, parse_scenario
from plant.node import RX_MESSAGES as PLANT_RX
from plant.node import TX_MESSAGES as PLANT_TX
from plant.node import DriverInputs, PlantNode
from plant.params import NEUTRAL, P1_GEARS, P2_GEARS, load_params
from tcm.calibration import load_calibration
from tcm.inputs import RX_MESSAGES as TCM_RX
from tcm.node import TX_MESSAGES as TCM_TX
from tcm.node import BUILDERS, TcmNode

DB = load_database()
MESSAGES = {m.name: m for m in DB.messages}
BY_ID = {m.frame_id: m for m in DB.messages}
KNOWN_IDS = sorted(BY_ID)
UNKNOWN_IDS = sorted({(i + d) & 0x7FF for i in KNOWN_IDS for d in (-2, -1, 1, 2, 0x400)} - set(KNOWN_IDS))
TICK_S = 0.01
LEVERS = [lv for lv in Lever if lv != Lever.INVALID]
PARAMS = load_params()
CAL = load_calibration()
SCENARIO = load_scenario("case1")       # launch and upshifts: the plant's driver presses on
FUZZ_SETTINGS = dict(deadline=None, database=None, derandomize=True,
                     suppress_health_check=list(HealthCheck))


def _limits(name: str, sig: str) -> tuple[float, float]:
    s = MESSAGES[name].get_signal_by_name(sig)
    return s.minimum, s.maximum


# --------------------------------------------------------------------------
# the hostile bus
# --------------------------------------------------------------------------

def _reseal(frame_id: int, data: bytearray, counter: int | None = None) -> bytearray:
    if counter is not None:
        data[1] = (data[1] & 0xF0) | (counter & 0x0F)
    data[0] = frame_crc(frame_id, data)
    return data


class HostileBus:
    """Frames for one node: mostly of the messages it consumes, the rest anything at all."""

    #: (kind, weight); the mixes reweight them
    KINDS = ("encoded", "sealed_raw", "stale", "jump", "random_known", "unknown", "extended",
             "remote", "error", "fd")
    MIXES = {
        "even": (20, 10, 8, 8, 14, 12, 8, 8, 6, 6),
        "mostly_valid": (70, 10, 5, 5, 3, 3, 1, 1, 1, 1),
        "mostly_garbage": (5, 15, 10, 10, 20, 15, 10, 5, 5, 5),
    }

    def __init__(self, rnd: random.Random, consumed: tuple[str, ...], mix: str) -> None:
        self.rnd = rnd
        self.consumed = consumed
        self.weights = self.MIXES[mix]
        self.encoder = Encoder()            # the other nodes' encoder: good counters and CRCs
        self.last: dict[int, can.Message] = {}
        self.counters = dict.fromkeys(KNOWN_IDS, 0)

    def _message_name(self) -> str:
        r = self.rnd
        return r.choice(self.consumed) if r.random() < 0.85 else r.choice(list(MESSAGES))

    def _value(self, lo: float, hi: float):
        r = self.rnd
        p = r.random()
        span = hi - lo
        if p < 0.6:
            return lo + span * r.random()
        if p < 0.75:
            return lo - span * r.random() * 2 if r.random() < 0.5 else hi + span * r.random() * 2
        if p < 0.8:
            return math.nan
        if p < 0.85:
            return r.choice((math.inf, -math.inf))
        if p < 0.9:
            return r.choice((10**400, -10**400, 1e308, -1e308, 2**63))
        return r.randrange(int(lo) - 2, int(hi) + 3)

    def encoded(self, name: str, values: dict | None = None) -> can.Message:
        msg = MESSAGES[name]
        if values is None:
            values = {s.name: self._value(s.minimum, s.maximum) for s in msg.signals
                      if self.rnd.random() < 0.9}
        frame = self.encoder.encode(name, values, 0.0)
        self.last[msg.frame_id] = frame
        return frame

    def _payload(self) -> bytearray:
        r = self.rnd
        if r.random() < 0.5:
            return bytearray(r.getrandbits(64).to_bytes(8, "little"))
        return bytearray(r.getrandbits(8) & r.getrandbits(8) & r.getrandbits(8) for _ in range(8))

    def next(self) -> can.Message:
        r = self.rnd
        kind = r.choices(self.KINDS, self.weights)[0]
        if kind == "encoded":
            return self.encoded(self._message_name())
        if kind == "sealed_raw":           # right CRC and counter, raw bits anything (out of range)
            fid = MESSAGES[self._message_name()].frame_id
            self.counters[fid] = (self.counters[fid] + 1) & 0x0F
            data = _reseal(fid, self._payload(), self.counters[fid])
            frame = can.Message(arbitration_id=fid, is_extended_id=False, data=data)
            self.last[fid] = frame
            return frame
        if kind in ("stale", "jump"):      # a valid CRC but a repeated or skipping counter
            fid = MESSAGES[self._message_name()].frame_id
            last = self.last.get(fid)
            if last is None:
                return self.encoded(BY_ID[fid].name)
            if kind == "stale" and r.random() < 0.5:
                return can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(last.data))
            data = bytearray(last.data)
            step = 0 if kind == "stale" else r.choice((2, 3, 7, 15, r.randrange(2, 16)))
            return can.Message(arbitration_id=fid, is_extended_id=False,
                               data=_reseal(fid, data, (data[1] & 0x0F) + step))
        if kind == "random_known":         # a known id, any DLC 0..8, any bytes
            fid = r.choice(KNOWN_IDS)
            n = r.choice((0, 1, 2, 3, 4, 5, 6, 7, 8, 8, 8, 8))
            data = bytearray(r.getrandbits(8) for _ in range(n))
            if n == 8 and r.random() < 0.3:
                _reseal(fid, data)
            dlc = n if r.random() < 0.8 else r.randrange(9)
            return can.Message(arbitration_id=fid, is_extended_id=False, dlc=dlc, data=data)
        if kind == "unknown":
            fid = r.choice(UNKNOWN_IDS) if r.random() < 0.6 else r.randrange(0x800)
            data = self._payload()
            if r.random() < 0.5 and fid <= 0x7FF:
                _reseal(fid, data)
            return can.Message(arbitration_id=fid, is_extended_id=False, data=data)
        if kind == "extended":             # often the number of a known id, sealed as if 11-bit
            fid = r.choice(KNOWN_IDS) if r.random() < 0.6 else r.randrange(1 << 29)
            data = self._payload()
            if fid <= 0x7FF:
                _reseal(fid, data, r.randrange(16))
            return can.Message(arbitration_id=fid, is_extended_id=True, data=data)
        if kind == "remote":
            return can.Message(arbitration_id=r.choice(KNOWN_IDS), is_extended_id=False,
                               is_remote_frame=True, dlc=r.randrange(9))
        if kind == "error":
            return can.Message(arbitration_id=r.randrange(0x800), is_error_frame=True,
                               is_extended_id=False, data=self._payload())
        fid = r.choice(KNOWN_IDS)          # CAN FD with a valid-looking classic payload inside
        data = _reseal(fid, self._payload()) + bytes(r.choice((0, 4, 8, 56)))
        return can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True, data=data)


# frames drawn by hypothesis itself (its integers and floats find the edges)
_drawn_frames = st.lists(st.tuples(
    st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF), st.integers(0, (1 << 29) - 1)),
    st.booleans(),                                   # extended
    st.sampled_from(("data", "data", "data", "remote", "error")),
    st.integers(0, 8),                               # dlc
    st.binary(max_size=8),
    st.booleans(),                                   # seal with a valid CRC
), max_size=20)

_numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                     st.integers(-(10**400), 10**400), st.booleans())


def _drawn_values(consumed: tuple[str, ...]):
    return st.lists(st.sampled_from(consumed).flatmap(
        lambda name: st.tuples(st.just(name), st.fixed_dictionaries(
            {}, optional={s.name: _numbers for s in MESSAGES[name].signals}))), max_size=8)


def _build_drawn(spec) -> can.Message:
    fid, ext, kind, dlc, data, seal = spec
    ext = ext or fid > 0x7FF
    data = bytearray(data)
    if seal and not ext and len(data) == 8:
        _reseal(fid, data)
    if kind == "remote":
        return can.Message(arbitration_id=fid, is_extended_id=ext, is_remote_frame=True, dlc=dlc)
    if kind == "error":
        return can.Message(arbitration_id=fid & 0x7FF, is_error_frame=True, data=data)
    return can.Message(arbitration_id=fid, is_extended_id=ext, dlc=dlc, data=data)


# --------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------

class OutputChecker:
    """What must hold of every frame a node sends, and of its counters across ticks."""

    def __init__(self, tx: tuple[str, ...]) -> None:
        self.tx_ids = {MESSAGES[n].frame_id for n in tx}
        self.counter: dict[int, int] = {}
        self.frames = 0

    def check(self, out, now_s: float) -> None:
        assert isinstance(out, list)
        for m in out:
            assert isinstance(m, can.Message)
            assert m.arbitration_id in self.tx_ids, hex(m.arbitration_id)
            assert not (m.is_extended_id or m.is_remote_frame or m.is_error_frame or m.is_fd)
            assert m.dlc == 8 and len(m.data) == 8
            assert m.timestamp == now_s
            data = bytes(m.data)
            assert data[0] == frame_crc(m.arbitration_id, data)
            c = data[1] & 0x0F
            last = self.counter.get(m.arbitration_id)
            assert last is None or c == (last + 1) & 0x0F, (hex(m.arbitration_id), last, c)
            self.counter[m.arbitration_id] = c
            msg = BY_ID[m.arbitration_id]
            values = DB.decode_message(m.arbitration_id, data, decode_choices=False)
            for sig in msg.signals:
                v = values[sig.name]
                assert math.isfinite(v) and sig.minimum - 1e-9 <= v <= sig.maximum + 1e-9, \
                    (msg.name, sig.name, v)
            self.frames += 1


def check_receiver(rx, node_frames_received: int, fed_total: int, now_s: float) -> None:
    assert rx.frames_fed == fed_total == node_frames_received
    assert rx.accepted + rx.errors_total + rx.ignored == rx.frames_fed
    assert set(rx.errors) == set(ERROR_KINDS)
    statuses = rx.statuses(now_s).values()
    assert sum(s.accepted for s in statuses) == rx.accepted
    # per message: what the receiver counts of a consumed message adds up to its own total
    per_message = sum(s.errors_total for s in statuses)
    assert per_message == rx.errors_total - rx.errors["unknown_id"] - rx.errors["not_data_frame"]


def check_in_dbc(name: str, values: dict, may_clip: frozenset = frozenset()) -> None:
    """Every value finite and on the DBC's raw grid inside [minimum, maximum] once rounded
    (-0.01 rpm of a stalled engine is 0 rpm on the wire, not a saturation)."""
    msg = MESSAGES[name]
    for sig, v in values.items():
        v = float(v)
        assert math.isfinite(v), (name, sig, v)
        if (name, sig) in may_clip:
            continue
        s = msg.get_signal_by_name(sig)
        half = abs(s.scale) / 2
        assert s.minimum - half < v < s.maximum + half, (name, sig, v)


def _in(name: str, sig: str, v: float) -> bool:
    lo, hi = _limits(name, sig)
    return math.isfinite(v) and lo <= v <= hi


def check_tcm(node: TcmNode, now_s: float, t0_s: float) -> None:
    inp, o = node.inputs, node.outputs
    assert inp is not None and inp.t_s == now_s          # read at this tick
    for k, v in inp._asdict().items():
        if isinstance(v, float):
            assert math.isfinite(v), (k, v)
    assert _in("TCM_ClutchCmd", "ClutchForceC1Setpoint", o.force_c1_n), o
    assert _in("TCM_ClutchCmd", "ClutchForceC2Setpoint", o.force_c2_n), o
    assert o.sync_p1 in (NEUTRAL, *P1_GEARS) and o.sync_p2 in (NEUTRAL, *P2_GEARS), o
    assert int(o.torque_request_mode) in (0, 1, 2), o
    assert _in("TCM_TorqueRequest", "TorqueRequestValue", o.torque_request_nm), o
    for v in o.clutch_temp_est_c:
        assert math.isfinite(v), o
    # every value the TCM hands its encoder is finite and inside the DBC (the encoder would
    # clip it, or replace a NaN, silently)
    for name, build in BUILDERS.items():
        check_in_dbc(name, build(o))


#: plant signals whose true value may lie beyond the DBC range, as a sensor of that range
#: would clip it too: the park pawl stopping a rolling car within a tick is beyond 1.3 g
PLANT_MAY_SATURATE = frozenset({("ABS_VehicleData", "VehicleAccelLong")})


def check_plant(node: PlantNode, now_s: float, t0_s: float) -> None:
    assert node.t_last_s == now_s
    pt = node.powertrain
    assert abs(pt.t_s - (now_s - t0_s)) < 1e-6, (pt.t_s, now_s, t0_s)   # integrated up to now
    assert np.isfinite(pt.x).all(), pt.x
    assert np.isfinite(pt.out).all(), pt.out
    i = node.inputs
    assert _in("TCM_ClutchCmd", "ClutchForceC1Setpoint", i.force_c1_set_n), i
    assert _in("TCM_ClutchCmd", "ClutchForceC2Setpoint", i.force_c2_set_n), i
    assert i.sync_p1 in (NEUTRAL, *P1_GEARS) and i.sync_p2 in (NEUTRAL, *P2_GEARS), i
    assert i.torque_request_mode in (0, 1, 2)
    assert math.isfinite(i.torque_request_nm)
    for f in (pt.force_c1_n, pt.force_c2_n):
        assert 0.0 <= f <= 8000.0 + 1e-6, f
    # every value the plant hands its encoder is finite and inside the DBC (the encoder would
    # clip it, or replace a NaN, silently)
    for name in node.schedule:
        check_in_dbc(name, node._signals(name), PLANT_MAY_SATURATE)


# --------------------------------------------------------------------------
# the runs
# --------------------------------------------------------------------------

def _fuzz_node(kind: str, examples: int, ticks: int, per_tick: tuple[int, int]) -> collections.Counter:
    """Run ``examples`` hypothesis examples of ``ticks`` ticks with per_tick frames each."""
    consumed = PLANT_RX if kind == "plant" else TCM_RX
    tally: collections.Counter = collections.Counter()

    @settings(max_examples=examples, **FUZZ_SETTINGS)
    @given(seed=st.integers(0, 2**64 - 1), mix=st.sampled_from(sorted(HostileBus.MIXES)),
           sizes=st.lists(st.integers(*per_tick), min_size=ticks, max_size=ticks),
           drawn=_drawn_frames, values=_drawn_values(consumed))
    def run(seed, mix, sizes, drawn, values):
        rnd = random.Random(seed)
        if kind == "plant":
            driver = SCENARIO if rnd.random() < 0.7 else (lambda t: DriverInputs(   # or a wild one
                app=rnd.random(), brake=rnd.random() * 0.2, lever=rnd.choice(LEVERS),
                tip_up=rnd.random() < 0.1, tip_down=rnd.random() < 0.1))
            node = PlantNode(PARAMS, driver)
            checker, check = OutputChecker(PLANT_TX), check_plant
        else:
            node = TcmNode(CAL)
            checker, check = OutputChecker(TCM_TX), check_tcm
        bus = HostileBus(rnd, consumed, mix)
        now_ms = rnd.randrange(0, 5000, 10)
        t0_s = now_ms / 1000.0
        fed = 0
        for k, n in enumerate(sizes):
            frames = [bus.next() for _ in range(n)]
            if k == 0:                      # hypothesis's own frames and values go in first
                frames[:0] = [_build_drawn(s) for s in drawn]
                frames[:0] = [bus.encoded(name, vals) for name, vals in values]
            for f in frames:
                f.timestamp = now_ms / 1000.0
            now_s = now_ms / 1000.0
            out = node.step(now_s, frames)
            fed += len(frames)
            checker.check(out, now_s)
            check(node, now_s, t0_s)
            check_receiver(node.receiver, node.frames_received, fed, now_s)
            if rnd.random() < 0.05:         # a quiet bus for a few ticks: messages time out
                for _ in range(rnd.randrange(1, 6)):
                    now_ms += 10
                    now_s = now_ms / 1000.0
                    out = node.step(now_s, [])
                    checker.check(out, now_s)
                    check(node, now_s, t0_s)
            now_ms += 10 if rnd.random() < 0.95 else rnd.choice((20, 40, 100, 500))
        rx = node.receiver
        tally["frames"] += fed
        tally["out_frames"] += checker.frames
        tally["accepted"] += rx.accepted
        tally["ignored"] += rx.ignored
        for e, v in rx.errors.items():
            tally[e] += v

    run()
    return tally


def _assert_coverage(tally: collections.Counter, n: int) -> None:
    assert tally["frames"] >= n, tally
    assert tally["out_frames"] > 0
    # every path of the receiver was taken ("malformed" needs objects that are not frames:
    # test_codec's fuzz feeds those)
    for k in (*(e for e in ERROR_KINDS if e != "malformed"), "accepted", "ignored"):
        assert tally[k] > 0, (k, tally)
    assert tally["accepted"] + tally["ignored"] + sum(tally[e] for e in ERROR_KINDS) == tally["frames"]


@pytest.mark.parametrize("kind", ["plant", "tcm"])
def test_fuzz_node_step_100k_frames(kind):
    # 80 examples x 30 ticks x >= 45 frames: >= 108 000 frames whatever hypothesis draws
    tally = _fuzz_node(kind, examples=80, ticks=30, per_tick=(45, 150))
    _assert_coverage(tally, 100_000)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["plant", "tcm"])
def test_fuzz_node_step_million_frames(kind, request):
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow: run with -m slow")
    # 500 examples x 60 ticks x >= 34 frames: >= 1 020 000 frames
    tally = _fuzz_node(kind, examples=500, ticks=60, per_tick=(34, 120))
    _assert_coverage(tally, 1_000_000)


# --------------------------------------------------------------------------
# garbage does not poison good data
# --------------------------------------------------------------------------

CLEAN_SCENARIO = """
name = "fuzz_clean"
description = "Launch and the 1-2 upshift: the clean recording garbage is mixed into."
duration_s = 4.0
app_pct = [[0.0, 0.0], [0.3, 60.0]]
"""


@functools.lru_cache(maxsize=1)
def clean_ticks() -> tuple[tuple[float, tuple[can.Message, ...]], ...]:
    """The frames of a recorded clean closed-loop run, grouped by the tick they were sent in."""
    result = run_lockstep(parse_scenario(CLEAN_SCENARIO, "fuzz_clean.toml"))
    assert result.frame_errors == 0
    ticks: dict[int, list[can.Message]] = collections.defaultdict(list)
    for m in result.log:
        ticks[int(round(m.timestamp / TICK_S))].append(m)
    return tuple((k * TICK_S, tuple(ticks[k])) for k in range(max(ticks) + 1))


#: how a garbage frame is made from a genuine one
FOREIGN = ("extended", "remote", "error", "unknown_id", "fd")      # not a frame of the message
CORRUPT = ("bit_flip", "wrong_dlc", "random_bytes", "replay")      # a copy failing its E2E checks


def _garbage(rnd: random.Random, kind: str, genuine: can.Message,
             last_seen: dict[int, can.Message]) -> can.Message:
    """A frame no receiver may accept (or, for a non-consumed id, use), made from a genuine one."""
    fid = genuine.arbitration_id
    data = bytearray(genuine.data)
    if kind == "replay" and fid not in last_seen:    # nothing to replay yet: it would be genuine
        kind = "bit_flip"
    if kind == "bit_flip":                  # one bit flipped: the CRC no longer matches
        data[rnd.randrange(8)] ^= 1 << rnd.randrange(8)
        return can.Message(arbitration_id=fid, is_extended_id=False, data=data)
    if kind == "wrong_dlc":                 # cut short
        n = rnd.choice((0, 1, 4, 7))
        return can.Message(arbitration_id=fid, is_extended_id=False, data=data[:n], dlc=n)
    if kind == "random_bytes":              # random bytes whose CRC is wrong
        data = bytearray(rnd.getrandbits(64).to_bytes(8, "little"))
        if data[0] == frame_crc(fid, data):
            data[0] ^= 0xFF
        return can.Message(arbitration_id=fid, is_extended_id=False, data=data)
    if kind == "replay":                    # the last genuine frame again: its counter repeats
        return can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(last_seen[fid].data))
    if kind == "extended":                  # the same number as a 29-bit id
        return can.Message(arbitration_id=fid, is_extended_id=True, data=data)
    if kind == "remote":
        return can.Message(arbitration_id=fid, is_extended_id=False, is_remote_frame=True, dlc=8)
    if kind == "error":
        return can.Message(arbitration_id=fid, is_error_frame=True, data=data)
    if kind == "unknown_id":                # an id the DBC does not have, sealed as if it did
        other = rnd.choice(UNKNOWN_IDS)
        return can.Message(arbitration_id=other, is_extended_id=False, data=_reseal(other, data))
    assert kind == "fd"                     # CAN FD carrying the genuine payload
    return can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True, data=data + bytes(8))


#: TcmInputs fields of each validity flag (the values of a group are compared while it is valid)
INPUT_GROUPS = {
    "engine_valid": ("omega_engine_rad_s", "torque_engine_nm", "torque_demand_nm", "app", "engine_running"),
    "vehicle_valid": ("v_vehicle_m_s", "brake", "brake_pressed", "steering_rad"),
    "lever_valid": ("lever", "tip_up", "tip_down"),
    "shafts_valid": ("omega_in1_rad_s", "omega_in2_rad_s", "omega_out_rad_s"),
    "feedback_valid": ("force_c1_n", "force_c2_n", "sync_p1", "sync_p2"),
}
GARBAGE_UNTIL_S = 2.5       # then the bus is clean again for the rest of the run


def _interleave(rnd, genuine, last_seen, kinds, rate, corrupt_spacing, since_corrupt):
    """The tick's genuine frames in order, garbage before and after each."""
    frames: list[can.Message] = []

    def pick(kind: str, g: can.Message) -> str:
        # a corrupt copy of a consumed message at most once per corrupt_spacing of its frames
        if kind not in CORRUPT or not corrupt_spacing or BY_ID[g.arbitration_id].name not in TCM_RX:
            return kind
        if since_corrupt.get(g.arbitration_id, corrupt_spacing) < corrupt_spacing:
            return rnd.choice(FOREIGN)
        since_corrupt[g.arbitration_id] = 0
        return kind

    for g in genuine:
        for _ in range(int(rate) + (rnd.random() < rate % 1)):     # about `rate` per genuine frame
            frames.append(_garbage(rnd, pick(rnd.choice(kinds), g), g, last_seen))
        frames.append(g)
        last_seen[g.arbitration_id] = g
        since_corrupt[g.arbitration_id] = since_corrupt.get(g.arbitration_id, corrupt_spacing) + 1
        if rnd.random() < 0.3:              # right after it: a replay repeats its counter
            kind = "replay" if "replay" in kinds else rnd.choice(kinds)
            frames.append(_garbage(rnd, pick(kind, g), g, last_seen))
    return frames


def _run_with_garbage(seed: int, rate: float, mix: str):
    rnd = random.Random(seed)
    kinds = FOREIGN if mix == "foreign" else FOREIGN + CORRUPT
    # "sparse": a corrupt copy of a consumed message at most once per 10 of its frames, which
    # any receiver must ride through; "dense": as many as the rate gives
    spacing = {"foreign": 0, "sparse": 10, "dense": 0}[mix]
    ref, tcm = TcmNode(CAL), TcmNode(CAL)
    last_seen: dict[int, can.Message] = {}
    since_corrupt: dict[int, int] = {}
    garbage = 0
    for now, genuine in clean_ticks():
        if now < GARBAGE_UNTIL_S:
            frames = _interleave(rnd, genuine, last_seen, kinds, rate, spacing, since_corrupt)
        else:
            frames = list(genuine)
        garbage += len(frames) - len(genuine)
        out_ref, out = ref.step(now, genuine), tcm.step(now, frames)
        yield now, ref, tcm, out_ref, out
    assert garbage > 0
    return


@settings(max_examples=30, **FUZZ_SETTINGS)
@given(seed=st.integers(0, 2**64 - 1), rate=st.sampled_from((0.3, 1.0, 3.0, 10.0)),
       mix=st.sampled_from(("foreign", "sparse", "dense")))
def test_garbage_interleaved_with_a_clean_run_does_not_poison_the_tcm(seed, rate, mix):
    """A recorded clean run with garbage between its frames: the TCM reads what a TCM fed
    only the clean run reads.  Frames that are not of a consumed message (other ids, other
    frame formats), at any rate, and corrupt copies that fail their CRC, DLC or counter
    check, sparse: exactly the same inputs and outputs, tick by tick.  Corrupt copies dense
    enough to make a receiver distrust the message (an E2E state machine may): never a wrong
    value -- a group, while valid, holds exactly the clean values -- and all back once the
    bus is clean."""
    for now, ref, tcm, out_ref, out in _run_with_garbage(seed, rate, mix):
        if mix != "dense":
            assert tcm.inputs == ref.inputs, now
            assert [bytes(m.data) for m in out] == [bytes(m.data) for m in out_ref], now
            continue
        for flag, fields in INPUT_GROUPS.items():
            if getattr(tcm.inputs, flag):
                assert getattr(ref.inputs, flag), (now, flag)
                for f in fields:
                    assert getattr(tcm.inputs, f) == getattr(ref.inputs, f), (now, flag, f)
    # no garbage frame was accepted, the clean run had no error, and the TCM reads valid,
    # moving inputs at the end, the same as the reference
    assert ref.receiver.errors_total == 0
    if mix != "dense":
        assert tcm.receiver.accepted == ref.receiver.accepted > 0
    assert tcm.inputs == ref.inputs
    inp = tcm.inputs
    assert all(getattr(inp, flag) for flag in INPUT_GROUPS), inp
    assert inp.v_vehicle_m_s > 1.0 and inp.omega_engine_rad_s > 50.0, inp
