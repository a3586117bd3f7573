"""The generated codec (dbc.fastcodec) behind Encoder / Receiver, bit-exact against cantools.

For every message of the shipped DBC: random in-range physical values (on and off the raw
grid, ints and floats, the boundaries and one raw step inside them) encode to the very bytes
cantools' ``Message.encode`` gives with our CRC and counter filled in; random payloads decode
to what cantools' ``Message.decode`` gives (raw values exact, physical values the same number
of the same type), and exactly the payloads with a raw value outside [minimum, maximum] are
rejected.  A synthetic DBC adds layouts the shipped one lacks (fields across three bytes,
signed odd-aligned fields, a negative scale, fractional offsets, a short frame without CRC).
No timing here: bench/codec.py measures the speed.
"""

from __future__ import annotations

import doctest
import math
import random

import can
import cantools
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dbc import Encoder, Receiver, load_database
from dbc import fastcodec
from dbc.database import e2e_signal_names, initial_raw

DB = load_database()
MESSAGES = [m.name for m in DB.messages]
FLOAT_EPS = 1e-12

SETTINGS = settings(max_examples=200, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


# -- reference helpers (straight from the contract, no dbc code) ---------------------------


def ref_crc8(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def ref_frame_crc(frame_id: int, data: bytes) -> int:
    return ref_crc8(bytes([frame_id & 0xFF, frame_id >> 8]) + bytes(data[1:8]))


def payload_signals(msg):
    e2e = set(e2e_signal_names(msg)) - {None}
    return [s for s in msg.signals if s.name not in e2e]


def raw_bounds(sig) -> tuple[int, int]:
    """Raw values of the DBC [minimum, maximum] (the contract keeps them on the grid)."""
    a = round((sig.minimum - sig.offset) / sig.scale)
    b = round((sig.maximum - sig.offset) / sig.scale)
    return min(a, b), max(a, b)


def phys(sig, raw):
    return raw * sig.scale + sig.offset


def ref_encode(db, msg, values: dict, counter: int | None) -> bytes:
    """cantools' own encoder (strict), CRC and counter filled the contract's way."""
    crc_name, counter_name = e2e_signal_names(msg)
    full = {}
    for sig in msg.signals:
        if sig.name in (crc_name, counter_name):
            full[sig.name] = 0
        elif sig.name in values:
            full[sig.name] = values[sig.name]
        else:
            full[sig.name] = phys(sig, initial_raw(sig, db))
    if counter_name is not None:
        full[counter_name] = counter
    data = bytearray(msg.encode(full, scaling=True, strict=True, padding=False))
    if crc_name is not None:
        data[0] = ref_frame_crc(msg.frame_id, data)
    return bytes(data)


def boundary_values(sig) -> list:
    """min, max, one raw step inside each, and (off grid) half a step inside each."""
    lo, hi = raw_bounds(sig)
    out = [phys(sig, lo), phys(sig, hi)]
    if hi > lo:
        out += [phys(sig, lo + 1), phys(sig, hi - 1)]
        out += [phys(sig, lo + 0.5), phys(sig, hi - 0.5)]  # exactly half way: half to even
    return [v for v in out if sig.minimum <= v <= sig.maximum]


def value_strategy(sig):
    lo, hi = raw_bounds(sig)
    on_grid = st.integers(lo, hi).map(lambda r: phys(sig, r))
    as_int = st.integers(math.ceil(sig.minimum), math.floor(sig.maximum))  # rounded to the grid
    anywhere = st.floats(sig.minimum, sig.maximum, allow_nan=False, allow_infinity=False)
    edges = st.sampled_from(boundary_values(sig))
    # raw * scale + offset can land one ulp outside [minimum, maximum] (127 * 0.1 >
    # 12.7): the encoder rightly counts that as a saturation, so keep inside
    return st.one_of(on_grid, as_int, anywhere, edges).map(
        lambda v: min(max(v, sig.minimum), sig.maximum))


def values_strategy(msg):
    """Every payload signal given or left out (-> initial value)."""
    return st.fixed_dictionaries({}, optional={s.name: value_strategy(s)
                                               for s in payload_signals(msg)})


def bit_field(sig) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def random_payload(rnd: random.Random, msg, in_range: bool) -> bytearray:
    """Raw values biased to the edges: of [minimum, maximum] if ``in_range``, else of
    the whole bit field (which includes one step beyond each limit)."""
    raw = {}
    for sig in msg.signals:
        lo, hi = raw_bounds(sig)
        bit_lo, bit_hi = bit_field(sig)
        if in_range:
            candidates = (lo, hi, lo + 1, hi - 1, rnd.randint(lo, hi))
            lim = (lo, hi)
        else:
            candidates = (bit_lo, bit_hi, lo - 1, hi + 1, lo, hi, rnd.randint(bit_lo, bit_hi))
            lim = (bit_lo, bit_hi)
        raw[sig.name] = min(max(rnd.choice(candidates), lim[0]), lim[1])
    return bytearray(msg.encode(raw, scaling=False, strict=False))


def assert_same_decode(msg, ours: dict, data: bytes) -> None:
    """Raw values exact; physical values the same number and type as cantools'."""
    ct_phys = msg.decode(bytes(data), decode_choices=False, scaling=True)
    ct_raw = msg.decode(bytes(data), decode_choices=False, scaling=False)
    assert list(ours) == list(ct_phys)
    for sig in msg.signals:
        got, want = ours[sig.name], ct_phys[sig.name]
        assert type(got) is type(want), sig.name
        assert round((got - sig.offset) / sig.scale) == ct_raw[sig.name], sig.name
        assert abs(got - want) <= FLOAT_EPS * max(1.0, abs(want)), sig.name
        assert got == want, sig.name  # and in fact the very same float


def in_contract_range(msg, data: bytes) -> bool:
    raw = msg.decode(bytes(data), decode_choices=False, scaling=False)
    for sig in msg.signals:
        lo, hi = raw_bounds(sig)
        if not lo <= raw[sig.name] <= hi:
            return False
    return True


# -- the shipped DBC ---------------------------------------------------------------------


def test_every_shipped_message_takes_the_generated_path():
    enc, rx = Encoder(), Receiver()
    for name in MESSAGES:
        assert enc._tx[name].fast and enc._tx[name].fast_encode is not None, name
        assert rx._by_name[name].decode is not None, name


def test_signed_signals_exist():
    """The DBC has signed signals, so the tests below cover two's complement."""
    signed = {(m.name, s.name) for m in DB.messages for s in m.signals if s.is_signed}
    assert ("HIL_ShaftSpeeds", "OutputShaftSpeed") in signed
    assert ("ABS_VehicleData", "SteeringWheelAngle") in signed
    assert ("ABS_VehicleData", "VehicleAccelLong") in signed


@pytest.mark.parametrize("name", MESSAGES)
def test_encode_bit_exact_against_cantools(name):
    msg = DB.get_message_by_name(name)
    enc = Encoder()
    rx = Receiver(messages=[name])
    clock = [0.0]

    @SETTINGS
    @given(values_strategy(msg))
    @example({s.name: boundary_values(s)[0] for s in payload_signals(msg)})   # all at min
    @example({s.name: boundary_values(s)[1] for s in payload_signals(msg)})   # all at max
    def check(values):
        counter = enc.next_counter(name)
        saturations = enc.saturations[name]
        frame = enc.encode(name, values, timestamp_s=clock[0])
        assert enc.saturations[name] == saturations  # in range: nothing replaced
        assert (frame.arbitration_id, frame.is_extended_id, frame.dlc) == (msg.frame_id, False, 8)
        assert frame.timestamp == clock[0] and isinstance(frame.data, bytearray)
        assert bytes(frame.data) == ref_encode(DB, msg, values, counter)
        # and the receiver takes it back to cantools' decode of the same bytes
        clock[0] += 0.001
        assert rx.feed(frame, clock[0]) == name
        assert_same_decode(msg, rx.value(name, clock[0]), frame.data)

    check()


@pytest.mark.parametrize(
    "name, sig", [(m.name, s.name) for m in DB.messages for s in payload_signals(m)]
)
def test_boundary_values_one_signal_at_a_time(name, sig):
    msg = DB.get_message_by_name(name)
    signal = msg.get_signal_by_name(sig)
    enc = Encoder()
    for value in boundary_values(signal):
        for v in {value, float(value)} | ({int(value)} if value == int(value) else set()):
            counter = enc.next_counter(name)
            frame = enc.encode(name, {sig: v}, 0.0)
            assert bytes(frame.data) == ref_encode(DB, msg, {sig: v}, counter), (sig, v)
    assert enc.saturations[name] == 0


@pytest.mark.parametrize("name", MESSAGES)
def test_saturation_matches_clamped_cantools_encode(name):
    """Out of range, NaN and inf: the frame cantools makes of the clamped (or initial) value."""
    msg = DB.get_message_by_name(name)
    sigs = payload_signals(msg)
    enc = Encoder()

    @SETTINGS
    @given(st.sampled_from(sigs), st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**20), 10**20),
        st.sampled_from([math.nan, math.inf, -math.inf, 10**400, -(10**400)]),
    ))
    def check(sig, value):
        counter = enc.next_counter(name)
        before = enc.saturations[name]
        frame = enc.encode(name, {sig.name: value}, 0.0)
        if value != value or value in (math.inf, -math.inf):
            expected = phys(sig, initial_raw(sig, DB))
        else:
            expected = min(max(value, sig.minimum), sig.maximum)
        saturated = not sig.minimum <= value <= sig.maximum
        assert enc.saturations[name] == before + saturated
        assert bytes(frame.data) == ref_encode(DB, msg, {sig.name: expected}, counter)

    check()


@pytest.mark.parametrize("name", MESSAGES)
def test_decode_random_payloads_against_cantools(name):
    """Any payload: the generated decoder gives cantools' decode, or None exactly when a
    raw value lies outside [minimum, maximum]."""
    msg = DB.get_message_by_name(name)
    decode = fastcodec.build_decoder(msg)
    rnd = random.Random(name)
    kinds = {"accepted": 0, "rejected": 0}
    for k in range(3000):
        data = random_payload(rnd, msg, in_range=k % 2 == 0)
        got = decode(data)
        if in_contract_range(msg, data):
            assert got is not None, data.hex()
            assert_same_decode(msg, got, data)
            kinds["accepted"] += 1
        else:
            assert got is None, data.hex()
            kinds["rejected"] += 1
    assert kinds["accepted"] > 100
    if any(fastcodec.raw_limits(s)[2] for s in msg.signals):
        assert kinds["rejected"] > 100


@pytest.mark.parametrize("name", MESSAGES)
def test_receiver_feed_decodes_like_cantools(name):
    """Through Receiver.feed, CRC and counter checks included."""
    msg = DB.get_message_by_name(name)
    rx = Receiver(messages=[name])
    rnd = random.Random(f"feed {name}")
    counter = 0
    for k in range(1000):
        data = random_payload(rnd, msg, in_range=k % 4 != 3)
        counter = (counter + 1) & 0x0F
        data[1] = (data[1] & 0xF0) | counter
        data[0] = ref_frame_crc(msg.frame_id, data)
        frame = can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=data)
        now = k * 0.001
        if in_contract_range(msg, data):
            assert rx.feed(frame, now) == name
            assert_same_decode(msg, rx.value(name, now), data)
        else:
            errors = rx.errors["out_of_range"]
            assert rx.feed(frame, now) is None
            assert rx.errors["out_of_range"] == errors + 1
    assert rx.accepted + rx.errors_total == rx.frames_fed == 1000


@given(st.sampled_from(MESSAGES), st.data())
@SETTINGS
def test_int_and_float_inputs_give_the_same_frame(name, data):
    msg = DB.get_message_by_name(name)
    sig = data.draw(st.sampled_from(payload_signals(msg)))
    lo, hi = raw_bounds(sig)
    value = phys(sig, data.draw(st.integers(lo, hi)))
    if value != int(value):
        return
    a, b = Encoder(), Encoder()
    assert a.encode(name, {sig.name: int(value)}, 0.0).data == \
        b.encode(name, {sig.name: float(value)}, 0.0).data


def test_generated_source_is_readable_and_doctested():
    result = doctest.testmod(fastcodec)
    assert result.attempted > 0 and result.failed == 0
    msg = DB.get_message_by_name("HIL_ShaftSpeeds")
    src = fastcodec.decoder_source(msg)
    assert "r4 -= 65536" in src               # signed OutputShaftSpeed
    assert "if r2 > 64000:" in src            # 16000 rpm range check on the raw value
    enc = Encoder()
    assert enc._tx["HIL_ShaftSpeeds"].fast_encode.source.startswith(
        "def encode_HIL_ShaftSpeeds(get, enc, tx, timestamp_s):")


# -- layouts the shipped DBC does not have ------------------------------------------------

ODD_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 291 Odd_Layout: 8 A
 SG_ Odd_CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ Odd_Counter : 8|4@1+ (1,0) [0|15] "" B
 SG_ Across3 : 13|13@1- (0.1,0.05) [-409.55|409.15] "" B
 SG_ Neg : 26|10@1+ (-0.5,100) [-400|100] "" B
 SG_ SignedTop : 57|7@1- (3,1) [-191|190] "" B
 SG_ FracOff : 36|20@1+ (0.001,-0.5) [-0.5|1000] "" B
 SG_ Bit : 56|1@1+ (1,0) [0|1] "" B
BO_ 292 Short_NoE2E: 3 A
 SG_ Lo : 0|5@1+ (1,0) [0|20] "" B
 SG_ Mid : 5|11@1- (0.25,-1) [-200|200] "" B
 SG_ Hi : 16|8@1+ (2,-40) [-40|470] "" B
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 291 10;
BA_ "GenMsgCycleTime" BO_ 292 20;
"""


@pytest.fixture(scope="module")
def odd_db():
    return cantools.database.load_string(ODD_DBC, database_format="dbc", strict=True)


@pytest.mark.parametrize("name", ["Odd_Layout", "Short_NoE2E"])
def test_odd_layouts_bit_exact(odd_db, name):
    msg = odd_db.get_message_by_name(name)
    enc = Encoder(odd_db)
    rx = Receiver(odd_db, messages=[name])
    assert enc._tx[name].fast and rx._by_name[name].decode is not None
    rnd = random.Random(name)
    for k in range(2000):
        values = {}
        for sig in payload_signals(msg):
            lo, hi = raw_bounds(sig)
            choice = rnd.random()
            if choice < 0.3:
                values[sig.name] = phys(sig, rnd.choice((lo, hi, lo + 1, hi - 1)))
            elif choice < 0.9:
                values[sig.name] = rnd.uniform(sig.minimum, sig.maximum)
            values[sig.name] = min(max(values.get(sig.name, sig.minimum), sig.minimum),
                                   sig.maximum)
        counter = enc.next_counter(name)
        frame = enc.encode(name, values, 0.0)
        assert frame.dlc == msg.length == len(frame.data)
        has_counter = e2e_signal_names(msg)[1] is not None
        assert bytes(frame.data) == ref_encode(odd_db, msg, values, counter if has_counter else None)
        assert enc.saturations[name] == 0
        assert rx.feed(frame, k * 0.001) == name
        assert_same_decode(msg, rx.value(name, k * 0.001), frame.data)
        # any payload of that length: cantools' decode or an out-of-range rejection
        data = random_payload(rnd, msg, in_range=False)
        got = fastcodec.build_decoder(msg)(data) if k < 50 else rx._by_name[name].decode(data)
        if in_contract_range(msg, data):
            assert_same_decode(msg, got, data)
        else:
            assert got is None
