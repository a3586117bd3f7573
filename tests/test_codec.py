"""Encoder / Receiver of the HS-CAN contract.

Where possible results are checked against an independent path: a bitwise
reference CRC, cantools' own ``Message.encode`` / ``Message.decode``, and a
frame classifier written here from the contract text.
"""

from __future__ import annotations

import collections
import doctest
import math
import random
import time

import can
import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dbc
from dbc import (
    E2E_ERROR_KINDS,
    E2E_MAX_ERRORS,
    E2E_RECOVERY_FRAMES,
    E2E_WINDOW_FRAMES,
    ERROR_KINDS,
    Encoder,
    MessageStatus,
    Receiver,
    crc8_sae_j1850,
    frame_crc,
    load_database,
    messages_received_by,
    messages_sent_by,
)
from dbc.database import initial_raw

DB = load_database()
MESSAGES = [m.name for m in DB.messages]
MSG_BY_ID = {m.frame_id: m for m in DB.messages}
KNOWN_IDS = sorted(MSG_BY_ID)
TCM_RX = messages_received_by("TCM")
#: what the TCM receives on a timer (HIL_SimClock comes once per tick of virtual time, no cycle)
TCM_RX_CYCLIC = [n for n in TCM_RX if DB.get_message_by_name(n).cycle_time]


# -- helpers ------------------------------------------------------------------


def ref_crc8(data: bytes) -> int:
    """Bitwise CRC-8 SAE J1850 straight from the definition (no table)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def ref_frame_crc(frame_id: int, data: bytes) -> int:
    return ref_crc8(bytes([frame_id & 0xFF, frame_id >> 8]) + bytes(data[1:8]))


def e2e(msg):
    crc = next(s.name for s in msg.signals if s.name.endswith("_CRC"))
    counter = next(s.name for s in msg.signals if s.name.endswith("_Counter"))
    return crc, counter


def payload_signals(msg):
    return [s for s in msg.signals if s.name not in e2e(msg)]


def initial_phys(sig):
    return initial_raw(sig) * sig.scale + sig.offset


def with_raw(frame: can.Message, **raw) -> can.Message:
    """Copy of ``frame`` with some signals set to raw values, CRC recomputed."""
    msg = MSG_BY_ID[frame.arbitration_id]
    values = msg.decode(bytes(frame.data), decode_choices=False, scaling=False)
    values.update(raw)
    data = bytearray(msg.encode(values, scaling=False, strict=False))
    data[0] = ref_frame_crc(msg.frame_id, data)
    return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=data)


def copy_frame(frame: can.Message, **changes) -> can.Message:
    kwargs = dict(
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        dlc=frame.dlc,
        data=bytearray(frame.data),
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=frame.is_error_frame,
        is_fd=frame.is_fd,
    )
    kwargs.update(changes)
    return can.Message(**kwargs)


def feed_outcome(rx: Receiver, frame, now_s) -> str:
    """Feed one frame; return 'accepted', 'held' (accepted while its message is E2E-invalid:
    counted, value held back), 'ignored' or the one error kind counted."""
    acc, ign, errs = rx.accepted, rx.ignored, dict(rx.errors)
    name = rx.feed(frame, now_s)
    if rx.accepted != acc:
        assert rx.accepted == acc + 1 and (name is None or name in rx.messages)
        assert (rx.ignored, rx.errors) == (ign, errs)
        return "accepted" if name is not None else "held"
    assert name is None
    if rx.ignored != ign:
        assert rx.ignored == ign + 1 and rx.errors == errs
        return "ignored"
    grown = [k for k in ERROR_KINDS if rx.errors[k] != errs[k]]
    assert len(grown) == 1, grown
    assert rx.errors[grown[0]] == errs[grown[0]] + 1
    return grown[0]


# -- CRC ------------------------------------------------------------------------


def test_crc_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize(
    "hexdata, crc",
    [  # AUTOSAR SWS CRC Library, CRC8 (SAE J1850) examples
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("332255AABBCCDDEEFF", 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_crc_reference_vectors(hexdata, crc):
    assert crc8_sae_j1850(bytes.fromhex(hexdata)) == crc
    assert ref_crc8(bytes.fromhex(hexdata)) == crc


@given(st.binary(max_size=64))
def test_crc_matches_bitwise_reference(data):
    assert crc8_sae_j1850(data) == ref_crc8(data)
    assert crc8_sae_j1850(bytearray(data)) == ref_crc8(data)


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_frame_crc_covers_data_id_and_bytes_1_to_7(frame_id, data):
    expected = ref_crc8(bytes([frame_id & 0xFF, frame_id >> 8]) + data[1:8])
    assert frame_crc(frame_id, data) == expected
    # byte 0 (the CRC itself) is not covered
    assert frame_crc(frame_id, bytes([data[0] ^ 0xFF]) + data[1:]) == expected


def test_frame_crc_depends_on_id_byte_order():
    data = bytes(8)
    assert frame_crc(0x120, data) == ref_crc8(b"\x20\x01" + bytes(7))
    assert frame_crc(0x120, data) != ref_crc8(b"\x01\x20" + bytes(7))


def test_frame_crc_rejects_non_11bit_id():
    with pytest.raises(ValueError):
        frame_crc(0x800, bytes(8))


# -- Encoder ----------------------------------------------------------------------


def _value_strategy(sig):
    lo, hi = sig.minimum, sig.maximum
    if sig.scale == 1 and sig.offset == 0:
        ints = st.integers(int(lo), int(hi))
        if sig.choices:
            return st.one_of(st.sampled_from(sorted(sig.choices)), ints)
        return ints
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def _values_strategy(msg):
    """Random in-range values; a signal may be left out (-> initial value)."""
    return st.fixed_dictionaries(
        {}, optional={s.name: _value_strategy(s) for s in payload_signals(msg)}
    )


_ROUNDTRIP_ENCODER = Encoder()  # shared: counters run on across examples


@pytest.mark.parametrize("name", MESSAGES)
def test_roundtrip_and_bit_exact_against_cantools(name):
    msg = DB.get_message_by_name(name)
    crc_name, counter_name = e2e(msg)
    enc = _ROUNDTRIP_ENCODER

    @settings(max_examples=150, deadline=None)
    @given(_values_strategy(msg))
    def check(values):
        counter = enc.next_counter(name)
        frame = enc.encode(name, values, timestamp_s=1.0)
        assert frame.arbitration_id == msg.frame_id
        assert not frame.is_extended_id and frame.dlc == 8 and len(frame.data) == 8
        assert enc.saturations[name] == 0
        full = {s.name: values.get(s.name, initial_phys(s)) for s in payload_signals(msg)}

        # 1. cantools decodes what we meant, to within half a scale step
        decoded = msg.decode(bytes(frame.data), decode_choices=False, scaling=True)
        for sig in payload_signals(msg):
            tol = abs(sig.scale) / 2 * (1 + 1e-9) + 1e-9
            assert abs(decoded[sig.name] - full[sig.name]) <= tol, sig.name
        assert decoded[counter_name] == counter

        # 2. cantools' own encoder gives the very same bytes
        ref = msg.encode(
            {**full, crc_name: frame.data[0], counter_name: counter},
            scaling=True,
            strict=True,
            padding=False,
        )
        assert ref == bytes(frame.data)

        # 3. and the CRC is right by the bitwise reference
        assert frame.data[0] == ref_frame_crc(msg.frame_id, ref)

        # 4. a receiver accepts it and reports cantools' decode
        rx = Receiver(messages=[name])
        assert rx.feed(frame, now_s=1.0) == name
        assert rx.value(name, now_s=1.0) == decoded

    check()


def test_missing_signals_take_initial_values():
    enc = Encoder()
    frame = enc.encode("ECM_EngineTemp", {}, 0.0)
    decoded = DB.decode_message(frame.arbitration_id, frame.data, decode_choices=False)
    assert decoded["EngineCoolantTemp"] == 90
    assert decoded["AmbientAirTemp"] == 20.0
    frame = enc.encode("ECM_EngineData", {"EngineSpeed": 800}, 0.0)
    decoded = DB.decode_message(frame.arbitration_id, frame.data, decode_choices=False)
    assert decoded["EngineTorqueActual"] == 0.0  # GenSigStartValue 800 raw
    assert decoded["EngineTorqueDriverDemand"] == 0.0
    assert decoded["EngineSpeed"] == 800.0
    frame = enc.encode("HIL_ActuatorFeedback", {}, 0.0)
    decoded = DB.decode_message(frame.arbitration_id, frame.data, decode_choices=False)
    assert decoded["ClutchTempC1"] == decoded["ClutchTempC2"] == 40
    assert enc.saturations["ECM_EngineTemp"] == 0


def test_frame_fields():
    frame = Encoder().encode("TCM_Status", {"CurrentGear": 3}, timestamp_s=12.5)
    assert isinstance(frame, can.Message)
    assert frame.arbitration_id == 0x1A0
    assert frame.is_extended_id is False
    assert frame.dlc == 8
    assert frame.timestamp == 12.5
    assert not frame.is_fd and not frame.is_remote_frame and not frame.is_error_frame


def test_counter_increments_and_wraps():
    enc = Encoder()
    rx = Receiver(messages=["GSM_Lever"])
    seen = []
    for i in range(40):
        frame = enc.encode("GSM_Lever", {"LeverPosition": 3}, i * 0.01)
        seen.append(frame.data[1] & 0x0F)
        assert rx.feed(frame, i * 0.01) == "GSM_Lever"  # 15 -> 0 is a +1 step
    assert seen == [i % 16 for i in range(40)]
    assert rx.errors_total == 0


def test_counters_are_per_message_and_per_encoder():
    a, b = Encoder(), Encoder()
    for _ in range(5):
        a.encode("GSM_Lever", {}, 0.0)
    assert a.next_counter("GSM_Lever") == 5
    assert a.next_counter("TCM_Status") == 0
    assert b.next_counter("GSM_Lever") == 0
    assert a.encode("TCM_Status", {}, 0.0).data[1] & 0x0F == 0


def test_crc_and_counter_values_from_caller_are_ignored():
    enc = Encoder()
    frame = enc.encode("GSM_Lever", {"Gsm_CRC": 0, "Gsm_Counter": 9, "TipUp": 1}, 0.0)
    assert frame.data[1] & 0x0F == 0
    assert frame.data[0] == ref_frame_crc(0x140, frame.data)


@pytest.mark.parametrize(
    "name, sig",
    [(m.name, s.name) for m in DB.messages for s in payload_signals(m)],
)
def test_saturation_to_both_limits(name, sig):
    signal = DB.get_message_by_name(name).get_signal_by_name(sig)
    enc = Encoder()
    rx = Receiver(messages=[name])
    span = signal.maximum - signal.minimum
    for k, (value, limit) in enumerate(
        [(signal.maximum + span, signal.maximum), (signal.minimum - span, signal.minimum),
         (1e300, signal.maximum), (-1e300, signal.minimum), (10**400, signal.maximum)]
    ):
        frame = enc.encode(name, {sig: value}, 0.0)
        decoded = DB.decode_message(frame.arbitration_id, frame.data, decode_choices=False)
        assert decoded[sig] == pytest.approx(limit, abs=1e-9)
        assert enc.saturations[name] == k + 1
        assert enc.saturated_signals[(name, sig)] == k + 1
        assert rx.feed(frame, 0.01 * k) == name  # a saturated frame is valid
    # exactly at the limits: not a saturation
    enc.encode(name, {sig: signal.maximum}, 0.0)
    enc.encode(name, {sig: signal.minimum}, 0.0)
    assert enc.saturations[name] == 5


def test_saturation_counts_each_signal():
    enc = Encoder()
    frame = enc.encode(
        "ABS_VehicleData", {"VehicleSpeed": 400.0, "SteeringWheelAngle": -999.0}, 0.0
    )
    decoded = DB.decode_message(frame.arbitration_id, frame.data)
    assert decoded["VehicleSpeed"] == 300.0
    assert decoded["SteeringWheelAngle"] == -780.0
    assert enc.saturations == {**dict.fromkeys(MESSAGES, 0), "ABS_VehicleData": 2}


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_and_inf_take_initial_value(bad):
    enc = Encoder()
    frame = enc.encode(
        "HIL_ActuatorFeedback",
        {"ClutchTempC1": bad, "ClutchTempC2": 100.0, "ClutchForceC1Actual": bad},
        0.0,
    )
    decoded = DB.decode_message(frame.arbitration_id, frame.data)
    assert decoded["ClutchTempC1"] == 40  # GenSigStartValue
    assert decoded["ClutchTempC2"] == 100
    assert decoded["ClutchForceC1Actual"] == 0
    assert enc.saturations["HIL_ActuatorFeedback"] == 2
    assert Receiver().feed(frame, 0.0) == "HIL_ActuatorFeedback"


def test_numeric_types_and_choice_names():
    import numpy as np

    enc = Encoder()
    frame = enc.encode(
        "GSM_Lever", {"LeverPosition": np.int64(4), "TipUp": True, "TipDown": np.float32(0)}, 0
    )
    decoded = DB.decode_message(0x140, frame.data, decode_choices=False)
    assert (decoded["LeverPosition"], decoded["TipUp"], decoded["TipDown"]) == (4, 1, 0)
    frame = enc.encode("GSM_Lever", {"LeverPosition": "D"}, 0)
    assert DB.decode_message(0x140, frame.data, decode_choices=False)["LeverPosition"] == 3
    named = DB.decode_message(0x140, frame.data)["LeverPosition"]  # NamedSignalValue
    frame = enc.encode("GSM_Lever", {"LeverPosition": named}, 0)
    assert DB.decode_message(0x140, frame.data, decode_choices=False)["LeverPosition"] == 3
    assert enc.saturations["GSM_Lever"] == 0


def test_programming_errors_raise():
    enc = Encoder()
    with pytest.raises(KeyError):
        enc.encode("NoSuchMessage", {}, 0.0)
    with pytest.raises(KeyError):
        enc.encode("GSM_Lever", {"LeverPositon": 3}, 0.0)  # typo
    with pytest.raises(TypeError):
        enc.encode("GSM_Lever", {"LeverPosition": None}, 0.0)
    with pytest.raises(ValueError):
        enc.encode("GSM_Lever", {"LeverPosition": "Drive"}, 0.0)
    # nothing was sent: counters unchanged
    assert enc.next_counter("GSM_Lever") == 0


def test_cycle_times():
    enc = Encoder()
    assert enc.cycle_time_s("ECM_EngineData") == 0.01
    assert enc.cycle_time_s("ECM_EngineTemp") == 0.1
    assert dbc.cycle_time_s("TCM_Status") == 0.01
    rx = Receiver()
    assert rx.timeout_s("ECM_EngineTemp") == pytest.approx(0.3)
    assert Receiver(timeout_cycles=5).timeout_s("GSM_Lever") == pytest.approx(0.05)


def test_node_message_sets():
    assert set(messages_sent_by("TCM")) == {"TCM_ClutchCmd", "TCM_TorqueRequest", "TCM_Status", "TCM_SimAck"}
    assert set(messages_received_by("TCM")) == {
        "HIL_ActuatorFeedback", "HIL_ShaftSpeeds", "ECM_EngineData",
        "ABS_VehicleData", "GSM_Lever", "ECM_EngineTemp", "HIL_SimClock",
    }
    assert set(messages_received_by("HIL_IO")) == {"TCM_ClutchCmd", "TCM_Status", "TCM_SimAck"}


# -- Receiver: good and bad frames ---------------------------------------------------


ABS = "ABS_VehicleData"


@pytest.fixture
def link():
    """An ABS sender and a TCM receiver that has seen one good frame at t=0."""
    enc = Encoder()
    rx = Receiver(messages=TCM_RX)
    assert rx.feed(enc.encode(ABS, {"VehicleSpeed": 50.0}, 0.0), 0.0) == ABS
    return enc, rx


def assert_rejected(rx, frame, kind, now_s=0.01):
    before = dict(rx.errors)
    assert feed_outcome(rx, frame, now_s) == kind
    assert rx.errors[kind] == before[kind] + 1
    # the last good value is kept -- until more than E2E_MAX_ERRORS E2E errors in the window make
    # the message E2E-invalid (these tests feed many bad frames in a row; test_e2e_* for that)
    if rx.status(ABS, now_s).e2e_invalid:
        assert rx.value(ABS, now_s) is None
    else:
        assert rx.get(ABS, "VehicleSpeed", now_s) == 50.0


def recover(enc, rx, now_s, frames=E2E_RECOVERY_FRAMES - 1):
    """Feed good ABS frames one 10 ms cycle apart; the time of the last."""
    for k in range(frames):
        now_s += 0.01
        rx.feed(enc.encode(ABS, {"VehicleSpeed": 60.0}, now_s), now_s)
    return now_s


def test_never_received():
    rx = Receiver(messages=["GSM_Lever"])
    assert rx.value("GSM_Lever", 5.0) is None
    assert rx.get("GSM_Lever", "LeverPosition", 5.0, default=-1) == -1
    st_ = rx.status("GSM_Lever", 5.0)
    assert isinstance(st_, MessageStatus)
    assert st_.timed_out and st_.last_rx_s is None and st_.age_s == math.inf
    assert (st_.accepted, st_.timeouts, st_.errors_total) == (0, 0, 0)


def test_accepted_values_and_status(link):
    enc, rx = link
    assert rx.value(ABS, 0.005)["VehicleSpeed"] == 50.0
    assert rx.feed(enc.encode(ABS, {"VehicleSpeed": 51.5}, 0.01), 0.01) == ABS
    s = rx.status(ABS, 0.015)
    assert s == MessageStatus(
        name=ABS, last_rx_s=0.01, age_s=pytest.approx(0.005), accepted=2,
        counter_errors=0, checksum_errors=0, dlc_errors=0, range_errors=0,
        malformed=0, timed_out=False, timeouts=0,
    )
    assert rx.get(ABS, "VehicleSpeed", 0.015) == 51.5
    # value() hands out a copy
    rx.value(ABS, 0.015)["VehicleSpeed"] = -1
    assert rx.get(ABS, "VehicleSpeed", 0.015) == 51.5
    assert set(rx.statuses(0.015)) == set(TCM_RX)


def test_unknown_id(link):
    enc, rx = link
    good = enc.encode(ABS, {"VehicleSpeed": 60.0}, 0.01)
    for fid in (0x121, 0x7FF, 0x000, 0x11F):
        data = bytearray(good.data)
        data[0] = ref_frame_crc(fid, data)  # even with a CRC valid for that id
        assert_rejected(rx, can.Message(arbitration_id=fid, is_extended_id=False, data=data),
                        "unknown_id")
    assert rx.errors["unknown_id"] == 4


def test_known_but_not_consumed_is_ignored(link):
    enc, rx = link
    frame = Encoder().encode("TCM_Status", {}, 0.01)  # the TCM's own frame
    assert feed_outcome(rx, frame, 0.01) == "ignored"
    junk = can.Message(arbitration_id=0x1A0, is_extended_id=False, data=b"\x01")
    assert feed_outcome(rx, junk, 0.01) == "ignored"  # not checked at all
    assert rx.ignored == 2 and rx.errors_total == 0
    with pytest.raises(KeyError):
        rx.value("TCM_Status", 0.01)


def test_wrong_dlc(link):
    enc, rx = link
    good = enc.encode(ABS, {"VehicleSpeed": 60.0}, 0.01)
    data = bytes(good.data)
    cases = [
        can.Message(arbitration_id=0x120, is_extended_id=False, data=data[:7]),  # short
        can.Message(arbitration_id=0x120, is_extended_id=False, data=data + b"\x00"),  # long
        can.Message(arbitration_id=0x120, is_extended_id=False, data=b""),
        can.Message(arbitration_id=0x120, is_extended_id=False, dlc=8, data=data[:7]),
        can.Message(arbitration_id=0x120, is_extended_id=False, dlc=7, data=data),
        can.Message(arbitration_id=0x120, is_extended_id=False, dlc=15, data=data),
    ]
    none_data = copy_frame(good)
    none_data.data = None
    cases.append(none_data)
    for frame in cases:
        assert_rejected(rx, frame, "wrong_dlc")
    assert rx.status(ABS, 0.01).dlc_errors == len(cases)
    # the counter was not consumed by any of them: the good frame still fits (accepted, no jump),
    # but 7 DLC errors in a row made the message E2E-invalid: its value returns after a clean run
    assert feed_outcome(rx, good, 0.01) == "held"
    t = recover(enc, rx, 0.01)
    assert rx.get(ABS, "VehicleSpeed", t) == 60.0


@pytest.mark.parametrize("byte", range(8))
def test_corrupted_crc_every_byte_and_bit(link, byte):
    enc, rx = link
    good = enc.encode(ABS, {"VehicleSpeed": 60.0}, 0.01)
    for bit in range(8):
        data = bytearray(good.data)
        data[byte] ^= 1 << bit
        assert_rejected(rx, copy_frame(good, data=data), "checksum")
    assert rx.status(ABS, 0.01).checksum_errors == 8
    # rejected frames did not advance the counter: the good frame is accepted (no jump); after 8
    # CRC errors the message is E2E-invalid until a clean run of good frames
    assert feed_outcome(rx, good, 0.02) == "held"
    assert rx.value(ABS, 0.02) is None
    t = recover(enc, rx, 0.02)
    assert rx.get(ABS, "VehicleSpeed", t) == 60.0


def test_frozen_counter_stops_acceptance_and_times_out(link):
    """A frozen counter: every repeat is rejected. Since the E2E state machine, the 3rd repeat
    (E2E_MAX_ERRORS + 1) makes the message invalid at 0.04 s, one cycle before its 3-cycle timeout
    would have (so it counts as an E2E invalidation, not a timeout), and the sender, once it runs
    again, is trusted after a clean run of E2E_RECOVERY_FRAMES frames rather than at once."""
    enc, rx = link
    frozen = enc.encode(ABS, {"VehicleSpeed": 50.0}, 0.01)
    assert rx.feed(frozen, 0.01) == ABS
    for k in range(2, 30):
        now = k * 0.01
        assert feed_outcome(rx, copy_frame(frozen), now) == "counter_repeat"
        if k - 1 <= E2E_MAX_ERRORS:
            assert rx.get(ABS, "VehicleSpeed", now) == 50.0
        else:
            assert rx.value(ABS, now) is None
            assert rx.status(ABS, now).timed_out and rx.status(ABS, now).e2e_invalid
    s = rx.status(ABS, 0.30)
    assert s.timed_out and s.timeouts == 0 and s.e2e_invalidations == 1
    assert s.counter_errors == 28 and s.accepted == 2
    # once the sender runs again its frames are good, but held back until the recovery run
    assert feed_outcome(rx, enc.encode(ABS, {"VehicleSpeed": 70.0}, 0.31), 0.31) == "held"
    assert rx.value(ABS, 0.31) is None
    t = recover(enc, rx, 0.31)
    assert t == pytest.approx(0.31 + 0.01 * (E2E_RECOVERY_FRAMES - 1))
    assert rx.get(ABS, "VehicleSpeed", t) == 60.0 and not rx.status(ABS, t).e2e_invalid
    assert rx.status(ABS, t).timeouts == 0


def test_skipped_counter_rejects_one_frame_then_resyncs(link):
    enc, rx = link  # counter 0 seen
    frames = [enc.encode(ABS, {"VehicleSpeed": 51.0 + i}, 0.0) for i in range(1, 8)]
    assert rx.feed(frames[0], 0.01) == ABS  # counter 1
    assert rx.feed(frames[1], 0.02) == ABS  # counter 2
    # frame with counter 3 is lost on the bus
    assert feed_outcome(rx, frames[3], 0.03) == "counter_jump"  # counter 4
    assert rx.get(ABS, "VehicleSpeed", 0.03) == 53.0  # frame 2's value kept
    assert rx.feed(frames[4], 0.04) == ABS  # counter 5: resynchronised
    assert rx.get(ABS, "VehicleSpeed", 0.04) == 56.0
    # a big jump (backwards) is rejected too
    assert feed_outcome(rx, frames[0], 0.05) == "counter_jump"
    assert rx.status(ABS, 0.05).counter_errors == 2


def test_first_frame_after_timeout_skips_the_jump_check(link):
    enc, rx = link  # counter 0 at t=0
    assert rx.feed(enc.encode(ABS, {"VehicleSpeed": 60.0}, 0.0), 0.01) == ABS
    for _ in range(6):
        enc.encode(ABS, {}, 0.0)  # sender restarts elsewhere in its cycle
    late = enc.encode(ABS, {"VehicleSpeed": 70.0}, 0.5)  # counter 8: a jump
    assert rx.feed(late, 0.5) == ABS
    s = rx.status(ABS, 0.5)
    assert s.timeouts == 1 and not s.timed_out and s.counter_errors == 0
    # ... but a repeated counter after a timeout is still refused
    assert feed_outcome(rx, copy_frame(late), 1.0) == "counter_repeat"
    assert rx.status(ABS, 1.0).timed_out


# -- E2E state machine ----------------------------------------------------------


def jumping(enc, n, step=2, t0=0.01):
    """n ABS frames 10 ms apart whose counter advances by ``step`` (CRC correct)."""
    out = []
    for k in range(n):
        for _ in range(step - 1):
            enc.encode(ABS, {}, 0.0)            # frames the receiver never sees
        out.append((t0 + 0.01 * k, enc.encode(ABS, {"VehicleSpeed": 80.0 + k}, t0 + 0.01 * k)))
    return out


def test_e2e_skipping_counter_is_invalid_at_the_third_jump_and_stays_so(link):
    """Before the E2E state machine, the 4th jumping frame found the message timed out and was
    accepted as a sender restart: one frame in four got through and the message never looked
    lost. Now the 3rd jump makes it invalid, and while invalid a jump is no restart."""
    enc, rx = link
    outcomes = [feed_outcome(rx, m, t) for t, m in jumping(enc, 40)]
    assert outcomes == ["counter_jump"] * 40
    s = rx.status(ABS, 0.40)
    assert s.e2e_invalid and s.timed_out and s.e2e_invalidations == 1 and s.accepted == 1
    # invalid from the 3rd bad frame (t = 0.03), before the 3-cycle timeout (age > 30 ms at 0.04)
    enc2 = Encoder()
    rx2 = Receiver(messages=TCM_RX)
    rx2.feed(enc2.encode(ABS, {"VehicleSpeed": 50.0}, 0.0), 0.0)
    for i, (t, m) in enumerate(jumping(enc2, 3)):
        rx2.feed(m, t)
        assert (rx2.value(ABS, t) is None) == (i + 1 > E2E_MAX_ERRORS), i
    assert rx2.status(ABS, 0.03).timeouts == 0


def test_e2e_recovers_after_a_clean_run_and_an_error_restarts_it(link):
    enc, rx = link
    t = 0.0
    for t, m in jumping(enc, 5):
        rx.feed(m, t)
    assert rx.status(ABS, t).e2e_invalid
    good = [enc.encode(ABS, {"VehicleSpeed": 90.0 + k}, 0.0) for k in range(2 * E2E_RECOVERY_FRAMES)]
    t0 = t
    # the first good frame resynchronises (its step from the last jump is 1), then: half a run,
    # one bad CRC, and the count starts again
    for k in range(E2E_RECOVERY_FRAMES // 2):
        t = t0 + 0.01 * (k + 1)
        assert feed_outcome(rx, good[k], t) == "held"
    bad = bytearray(good[E2E_RECOVERY_FRAMES // 2].data)
    bad[0] ^= 0xFF
    t += 0.01
    assert feed_outcome(rx, copy_frame(good[0], data=bad), t) == "checksum"
    outcomes = []
    for k in range(E2E_RECOVERY_FRAMES // 2, E2E_RECOVERY_FRAMES // 2 + E2E_RECOVERY_FRAMES):
        t += 0.01
        outcomes.append(feed_outcome(rx, good[k], t))
    assert outcomes == ["held"] * (E2E_RECOVERY_FRAMES - 1) + ["accepted"]
    assert rx.get(ABS, "VehicleSpeed", t) == 90.0 + E2E_RECOVERY_FRAMES // 2 + E2E_RECOVERY_FRAMES - 1
    assert not rx.status(ABS, t).e2e_invalid and rx.status(ABS, t).e2e_invalidations == 1


@pytest.mark.parametrize("every,invalid", [(5, False), (4, True), (3, True)])
def test_e2e_window_tolerates_isolated_errors_only(every, invalid):
    """One bad CRC every 5th frame is at most 2 in any 10: tolerated, the value never lapses; every
    4th or 3rd frame puts a 3rd error in some window: invalid."""
    enc = Encoder()
    rx = Receiver(messages=TCM_RX)
    lapses = 0
    for k in range(200):
        t = 0.01 * k
        m = enc.encode(ABS, {"VehicleSpeed": 50.0}, t)
        if k % every == every - 1:
            data = bytearray(m.data)
            data[0] ^= 0x01
            m = copy_frame(m, data=data)
        rx.feed(m, t)
        lapses += rx.value(ABS, t) is None
    s = rx.status(ABS, 2.0)
    assert (s.e2e_invalidations > 0) == invalid
    assert (lapses > 0) == invalid
    assert s.timeouts == 0                # never 3 cycles without a good frame


def test_e2e_parameters_are_checked_and_can_be_set():
    with pytest.raises(ValueError, match="e2e_window"):
        Receiver(messages=TCM_RX, e2e_window=0)
    with pytest.raises(ValueError, match="e2e_max_errors"):
        Receiver(messages=TCM_RX, e2e_window=4, e2e_max_errors=4)
    with pytest.raises(ValueError, match="e2e_recovery_frames"):
        Receiver(messages=TCM_RX, e2e_recovery_frames=0)
    enc = Encoder()
    rx = Receiver(messages=TCM_RX, e2e_window=4, e2e_max_errors=0, e2e_recovery_frames=2)
    rx.feed(enc.encode(ABS, {}, 0.0), 0.0)
    m = enc.encode(ABS, {}, 0.01)
    data = bytearray(m.data)
    data[0] ^= 0x01
    assert feed_outcome(rx, copy_frame(m, data=data), 0.01) == "checksum"
    assert rx.status(ABS, 0.01).e2e_invalid          # 0 errors allowed: the first one counts
    assert feed_outcome(rx, m, 0.02) == "held"
    assert feed_outcome(rx, enc.encode(ABS, {}, 0.03), 0.03) == "accepted"


def test_feed_counts_timeouts_without_status_calls(link):
    enc, rx = link
    for k in range(1, 6):  # five outages of 50 ms, no status() in between
        assert rx.feed(enc.encode(ABS, {}, 0.0), k * 0.05) == ABS
    assert rx.status(ABS, 0.25).timeouts == 5


OUT_OF_RANGE_CASES = [
    ("ECM_EngineData", "AccelPedalPosition", 255),  # 102 % > 100 %
    ("ECM_EngineData", "EngineTorqueActual", 2001),  # 600.5 Nm
    ("ABS_VehicleData", "VehicleSpeed", 65535),  # 655.35 km/h > 300
    ("ABS_VehicleData", "SteeringWheelAngle", -7801),  # -780.1 deg
    ("TCM_Status", "ShiftPhase", 6),
    ("TCM_Status", "DriveMode", 7),
    ("HIL_ActuatorFeedback", "SyncEngagedP1", 9),
    ("TCM_TorqueRequest", "TorqueRequestMode", 3),
    ("HIL_ShaftSpeeds", "OutputShaftSpeed", -32001),
    ("TCM_ClutchCmd", "ClutchForceC2Setpoint", 16001),
]


@pytest.mark.parametrize("name, sig, raw", OUT_OF_RANGE_CASES)
def test_out_of_range_raw_value(name, sig, raw):
    enc = Encoder()
    rx = Receiver(messages=[name])
    assert rx.feed(enc.encode(name, {}, 0.0), 0.0) == name
    good = rx.value(name, 0.0)
    bad = with_raw(enc.encode(name, {}, 0.01), **{sig: raw})
    assert feed_outcome(rx, bad, 0.01) == "out_of_range"
    assert rx.value(name, 0.01) == good
    assert rx.status(name, 0.01).range_errors == 1
    # the checksum-valid frame still advanced the counter
    assert rx.feed(enc.encode(name, {}, 0.02), 0.02) == name


def _edge_cases():
    """Every signal whose bit field can carry values beyond [min, max]."""
    cases = []
    for msg in DB.messages:
        for sig in payload_signals(msg):
            if sig.is_signed:
                bit_lo, bit_hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
            else:
                bit_lo, bit_hi = 0, (1 << sig.length) - 1
            lo = round((sig.minimum - sig.offset) / sig.scale)
            hi = round((sig.maximum - sig.offset) / sig.scale)
            if lo > bit_lo:
                cases.append((msg.name, sig.name, lo, lo - 1))
            if hi < bit_hi:
                cases.append((msg.name, sig.name, hi, hi + 1))
    return cases


EDGE_CASES = _edge_cases()


def test_edge_cases_exist():
    names = {(m, s) for m, s, _, _ in EDGE_CASES}
    assert ("ABS_VehicleData", "VehicleSpeed") in names
    assert ("ECM_EngineData", "AccelPedalPosition") in names
    assert ("GSM_Lever", "LeverPosition") not in names  # 0..15 is the whole field


@pytest.mark.parametrize("name, sig, edge, beyond", EDGE_CASES)
def test_range_limit_accepted_one_step_beyond_rejected(name, sig, edge, beyond):
    enc = Encoder()
    rx = Receiver(messages=[name])
    assert feed_outcome(rx, with_raw(enc.encode(name, {}, 0.0), **{sig: edge}), 0.0) == "accepted"
    assert feed_outcome(rx, with_raw(enc.encode(name, {}, 0.0), **{sig: beyond}), 0.01) == (
        "out_of_range"
    )


def test_undefined_enum_value_inside_range_is_accepted():
    """LeverPosition 9 has no VAL_ entry but lies in [0, 15]: not a range error."""
    enc = Encoder()
    rx = Receiver(messages=["GSM_Lever"])
    assert rx.feed(with_raw(enc.encode("GSM_Lever", {}, 0.0), LeverPosition=9), 0.0)
    assert rx.get("GSM_Lever", "LeverPosition", 0.0) == 9


def test_not_data_frames(link):
    enc, rx = link
    good = enc.encode(ABS, {"VehicleSpeed": 60.0}, 0.01)
    cases = [
        copy_frame(good, is_remote_frame=True),
        copy_frame(good, is_error_frame=True),
        copy_frame(good, is_extended_id=True),
        copy_frame(good, is_fd=True),
        can.Message(is_error_frame=True),
        can.Message(arbitration_id=0x120, is_extended_id=False, is_remote_frame=True, dlc=8),
    ]
    for frame in cases:
        assert_rejected(rx, frame, "not_data_frame")
    assert rx.feed(good, 0.01) == ABS


def test_malformed_inputs(link):
    enc, rx = link
    good = enc.encode(ABS, {"VehicleSpeed": 60.0}, 0.01)
    bad_list = copy_frame(good)
    bad_list.data = [300] * 8
    bad_str = copy_frame(good)
    bad_str.data = "abcdefgh"
    for frame in (None, object(), "frame", 0x120, bad_list, bad_str):
        assert_rejected(rx, frame, "malformed")
    for now in (math.nan, math.inf, None, "0.01"):
        assert feed_outcome(rx, good, now) == "malformed"
    assert rx.status(ABS, 0.01).malformed == 2  # the two attributable to ABS
    # a data list of valid byte values is as good as bytes
    as_list = copy_frame(good)
    as_list.data = list(good.data)
    assert rx.feed(as_list, 0.01) == ABS


@pytest.mark.parametrize("name", TCM_RX_CYCLIC)
def test_timeout_boundary(name):
    enc = Encoder()
    rx = Receiver(messages=TCM_RX)
    timeout = 3 * enc.cycle_time_s(name)
    t0 = 12.345  # not a round number: the boundary must survive float rounding
    assert rx.feed(enc.encode(name, {}, t0), t0) == name
    assert rx.value(name, t0 + timeout) is not None  # exactly 3 cycles: still valid
    assert not rx.status(name, t0 + timeout).timed_out
    assert rx.value(name, t0 + timeout + 1e-6) is None  # just over: timed out
    s = rx.status(name, t0 + timeout + 1e-6)
    assert s.timed_out and s.timeouts == 1
    assert s.age_s == pytest.approx(timeout + 1e-6)
    assert s.last_rx_s == t0
    assert rx.status(name, t0 + 10.0).timeouts == 1  # one transition, counted once


def test_timeout_cycles_parameter():
    enc = Encoder()
    rx = Receiver(messages=["GSM_Lever"], timeout_cycles=5)
    rx.feed(enc.encode("GSM_Lever", {}, 0.0), 0.0)
    assert rx.value("GSM_Lever", 0.05) is not None
    assert rx.value("GSM_Lever", 0.0501) is None


def test_receiver_argument_errors():
    with pytest.raises(TypeError):
        Receiver(messages="GSM_Lever")
    with pytest.raises(KeyError):
        Receiver(messages=["GSM_Levr"])
    with pytest.raises(ValueError):
        Receiver(timeout_cycles=0)
    rx = Receiver(messages=["GSM_Lever"])
    with pytest.raises(KeyError):
        rx.get("GSM_Lever", "NoSuchSignal", 0.0)
    with pytest.raises(KeyError):
        rx.status("ABS_VehicleData", 0.0)


# -- a message outside the Intel fast path (cantools encodes it) -----------------------

MOTOROLA_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 291 Test_Moto: 8 A
 SG_ Tst_CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ Tst_Counter : 8|4@1+ (1,0) [0|15] "" B
 SG_ MotoTorque : 23|16@0- (0.5,0) [-1000|1000] "Nm" B
 SG_ Flag : 12|1@1+ (1,0) [0|1] "" B
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 291 20;
"""


def test_big_endian_message_through_cantools_path():
    db = cantools.database.load_string(MOTOROLA_DBC, database_format="dbc", strict=True)
    enc = Encoder(db)
    rx = Receiver(db)
    assert enc.cycle_time_s("Test_Moto") == 0.02
    for k, (value, expected) in enumerate([(-123.4, -123.5), (5000.0, 1000.0), (math.nan, 0.0)]):
        frame = enc.encode("Test_Moto", {"MotoTorque": value, "Flag": 1}, k * 0.02)
        assert frame.data[1] & 0x0F == k
        assert frame.data[0] == ref_frame_crc(291, frame.data)
        decoded = db.decode_message(291, frame.data)
        assert decoded["MotoTorque"] == expected and decoded["Flag"] == 1
        assert rx.feed(frame, k * 0.02) == "Test_Moto"
    assert enc.saturations["Test_Moto"] == 2
    bad = with_raw_db(db, frame, MotoTorque=2001)
    assert feed_outcome(rx, bad, 0.1) == "out_of_range"


def with_raw_db(db, frame, **raw):
    msg = db.get_message_by_frame_id(frame.arbitration_id)
    values = msg.decode(bytes(frame.data), decode_choices=False, scaling=False)
    values.update(raw)
    values[e2e(msg)[1]] = (values[e2e(msg)[1]] + 1) & 0x0F
    data = bytearray(msg.encode(values, scaling=False, strict=False))
    data[0] = ref_frame_crc(msg.frame_id, data)
    return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=data)


# -- fuzz: feed never raises and every frame is accounted for -------------------------

NEAR_IDS = sorted({i + d for i in KNOWN_IDS for d in range(-3, 4)} - set(KNOWN_IDS))
RX_CONFIGS = {
    "TCM": TCM_RX,
    "HIL_IO": messages_received_by("HIL_IO"),
    "ECM": messages_received_by("ECM"),
    "all": tuple(MESSAGES),
}


def expected_static(rx_messages: frozenset, frame, now_s) -> str:
    """The outcome that does not depend on receiver state, from the contract
    alone; 'stateful' where the counter / range / decode checks decide."""
    if not isinstance(frame, can.Message) or not isinstance(now_s, float) or not math.isfinite(
        now_s
    ):
        return "malformed"
    if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id or frame.is_fd:
        return "not_data_frame"
    msg = MSG_BY_ID.get(frame.arbitration_id)
    if msg is None:
        return "unknown_id"
    if msg.name not in rx_messages:
        return "ignored"
    data = frame.data
    if data is None:
        return "wrong_dlc"
    try:
        data = bytes(data)
    except (TypeError, ValueError):
        return "malformed"
    if frame.dlc != 8 or len(data) != 8:
        return "wrong_dlc"
    if data[0] != ref_frame_crc(frame.arbitration_id, data):
        return "checksum"
    return "stateful"


def raw_in_range(msg, data: bytes) -> bool:
    raw = msg.decode(data, decode_choices=False, scaling=False)
    for sig in msg.signals:
        phys = raw[sig.name] * sig.scale + sig.offset
        if not sig.minimum - 1e-9 <= phys <= sig.maximum + 1e-9:
            return False
    return True


class FrameFactory:
    """Random frames: mostly at and near known ids, some with correct CRCs."""

    def __init__(self, rnd: random.Random):
        self.rnd = rnd
        self.counters = {i: 0 for i in KNOWN_IDS}
        self.now = 0.0

    def _payload(self) -> bytearray:
        r = self.rnd
        mode = r.random()
        if mode < 0.4:
            return bytearray(r.getrandbits(64).to_bytes(8, "little"))
        if mode < 0.8:  # sparse: mostly in range
            return bytearray((r.getrandbits(8) & r.getrandbits(8) & r.getrandbits(8))
                             for _ in range(8))
        return bytearray(8)

    def _sealed(self, fid: int, data: bytearray) -> bytearray:
        r = self.rnd
        if fid in self.counters and len(data) >= 2:
            mode = r.random()
            if mode < 0.8:
                self.counters[fid] = (self.counters[fid] + 1) & 0x0F
            elif mode < 0.9:
                self.counters[fid] = r.randrange(16)
            data[1] = (data[1] & 0xF0) | self.counters[fid]
        if len(data) >= 8 and fid <= 0x7FF:
            data[0] = frame_crc(fid, data)
        return data

    def next(self):
        """(frame, now_s)"""
        r = self.rnd
        self.now += r.random() * 0.004 if r.random() > 0.01 else 0.2
        now = self.now
        p = r.random()
        if p < 0.45:  # good-looking frame of a known message
            fid = r.choice(KNOWN_IDS)
            frame = can.Message(arbitration_id=fid, is_extended_id=False,
                                data=self._sealed(fid, self._payload()))
        elif p < 0.57:  # known id, random bytes
            fid = r.choice(KNOWN_IDS)
            frame = can.Message(arbitration_id=fid, is_extended_id=False, data=self._payload())
        elif p < 0.69:  # near a known id
            fid = r.choice(NEAR_IDS)
            data = self._payload()
            if r.random() < 0.5:
                data = self._sealed(fid, data)
            frame = can.Message(arbitration_id=fid, is_extended_id=False, data=data)
        elif p < 0.75:  # any 11-bit id
            fid = r.randrange(0x800)
            frame = can.Message(arbitration_id=fid, is_extended_id=False, data=self._payload())
        elif p < 0.80:  # extended id, sometimes the number of a known one
            fid = r.choice(KNOWN_IDS) if r.random() < 0.5 else r.randrange(1 << 29)
            frame = can.Message(arbitration_id=fid, is_extended_id=True,
                                data=self._sealed(fid, self._payload()))
        elif p < 0.85:  # remote, error and FD frames
            fid = r.choice(KNOWN_IDS)
            kind = r.randrange(3)
            data = self._sealed(fid, self._payload())
            if kind == 0:
                frame = can.Message(arbitration_id=fid, is_extended_id=False,
                                    is_remote_frame=True, dlc=r.choice((0, 8)))
            elif kind == 1:
                frame = can.Message(arbitration_id=r.randrange(0x800), is_error_frame=True,
                                    is_extended_id=False, data=data)
            else:
                data += bytes(r.randrange(57))
                frame = can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True,
                                    data=data)
        elif p < 0.95:  # random dlc and data length
            fid = r.choice(KNOWN_IDS) if r.random() < 0.7 else r.choice(NEAR_IDS)
            data = bytearray(r.getrandbits(8) for _ in range(r.choice((0, 1, 7, 8, 9, 12, 64))))
            if r.random() < 0.5:
                data = self._sealed(fid, data)
            frame = can.Message(arbitration_id=fid, is_extended_id=False, data=data,
                                dlc=r.choice((None, 0, 7, 8, 9, 15, 64)))
        else:  # not really frames at all
            frame = self._weird()
            if r.random() < 0.2:
                now = r.choice((math.nan, math.inf, -math.inf))
        return frame, now

    def _weird(self):
        r = self.rnd
        k = r.randrange(7)
        fid = r.choice(KNOWN_IDS)
        frame = can.Message(arbitration_id=fid, is_extended_id=False,
                            data=self._sealed(fid, self._payload()))
        if k == 0:
            return None
        if k == 1:
            return r.choice((object(), "frame", 42, b"\x00" * 8))
        if k == 2:
            frame.data = None
        elif k == 3:
            frame.data = list(frame.data)  # valid byte values
        elif k == 4:
            frame.data = [r.randrange(-300, 600) for _ in range(8)]
        elif k == 5:
            frame.arbitration_id = r.choice((-1, 1 << 40, 0x120 + 0x800))
        else:
            frame.dlc = None
        return frame


class ReferenceModel:
    """Counter / range / timeout / E2E-window rules of one consumed message, from the contract."""

    def __init__(self, msg, timeout_cycles=3):
        self.msg = msg
        # an event message (no cycle time: HIL_SimClock, TCM_SimAck) never times out
        self.timeout_s = timeout_cycles * msg.cycle_time / 1000.0 if msg.cycle_time else math.inf
        self.last_counter = None
        self.last_rx_s = None
        self.valid = False
        self.timeouts = 0
        self.window = collections.deque(maxlen=E2E_WINDOW_FRAMES)   # True: an E2E error
        self.invalid = False
        self.ok_run = 0
        self.unread = False            # the last frame was rejected before its counter was read

    def age_out(self, now_s):
        if self.valid and now_s - self.last_rx_s > self.timeout_s + 1e-9:
            self.valid = False
            self.timeouts += 1

    def outcome(self, kind: str) -> str:
        """Apply a frame's outcome to the E2E state; 'held' for a good frame while invalid."""
        unread, self.unread = self.unread, kind in ("wrong_dlc", "checksum", "malformed")
        if kind in E2E_ERROR_KINDS:
            if self.invalid:
                self.ok_run = 0
            elif kind == "counter_jump" and unread:
                self.window.append(False)   # the jump over the frame rejected unread: counted once
            else:
                self.window.append(True)
                if sum(self.window) > E2E_MAX_ERRORS:
                    self.invalid, self.ok_run, self.valid = True, 0, False
        elif kind == "accepted":
            if self.invalid:
                self.ok_run += 1
                if self.ok_run < E2E_RECOVERY_FRAMES:
                    return "held"
                self.invalid = False
                self.window.clear()
            else:
                self.window.append(False)
            self.valid = True
        return kind

    def expect(self, data: bytes, now_s: float) -> str:
        self.age_out(now_s)
        counter, last = data[1] & 0x0F, self.last_counter
        self.last_counter = counter
        if last is not None:
            step = (counter - last) % 16
            if step == 0:
                return self.outcome("counter_repeat")
            if step != 1 and (self.valid or self.invalid):
                return self.outcome("counter_jump")
        if not raw_in_range(self.msg, data):
            return self.outcome("out_of_range")
        self.last_rx_s = now_s
        return self.outcome("accepted")


def _check_frames(rx: Receiver, frames, tally: collections.Counter) -> None:
    consumed = frozenset(rx.messages)
    models = {MSG_BY_ID[i].name: ReferenceModel(MSG_BY_ID[i]) for i in KNOWN_IDS
              if MSG_BY_ID[i].name in consumed}
    last_now = 0.0
    for frame, now in frames:
        expected = expected_static(consumed, frame, now)
        model = None
        if expected in ("wrong_dlc", "checksum", "malformed", "stateful") and isinstance(frame, can.Message) \
                and isinstance(now, float) and math.isfinite(now):   # else rejected before the message
            model = models.get(getattr(MSG_BY_ID.get(frame.arbitration_id), "name", None))
        if model is not None and expected != "stateful":
            model.age_out(now)              # the receiver ages a message out on each of its frames
            expected = model.outcome(expected)
        if expected == "stateful":
            expected = models[MSG_BY_ID[frame.arbitration_id].name].expect(
                bytes(frame.data), now)
        got = feed_outcome(rx, frame, now)
        tally[got] += 1
        assert got == expected, (frame, now)
        if isinstance(now, float) and math.isfinite(now):
            last_now = now
    assert rx.accepted + rx.errors_total + rx.ignored == rx.frames_fed
    statuses = rx.statuses(last_now)
    assert sum(s.accepted for s in statuses.values()) == rx.accepted
    for name, model in models.items():
        model.age_out(last_now)
        assert statuses[name].timeouts == model.timeouts, name
        assert statuses[name].timed_out == (not model.valid), name
        assert statuses[name].last_rx_s == model.last_rx_s, name
    # whatever is stored as a good value is inside the contract
    for name in rx.messages:
        msg = DB.get_message_by_name(name)
        values = rx.value(name, last_now)
        if values is not None:
            for sig in msg.signals:
                assert sig.minimum - 1e-9 <= values[sig.name] <= sig.maximum + 1e-9


_drawn_frame = st.builds(
    lambda fid, ext, dlc, data, seal, remote, fd: (fid, ext, dlc, data, seal, remote, fd),
    fid=st.one_of(st.sampled_from(KNOWN_IDS), st.sampled_from(NEAR_IDS),
                  st.integers(0, 0x7FF), st.integers(0, (1 << 29) - 1)),
    ext=st.booleans(),
    dlc=st.one_of(st.none(), st.integers(0, 64)),
    data=st.binary(max_size=64),
    seal=st.booleans(),
    remote=st.booleans(),
    fd=st.booleans(),
)


def _build(spec, factory: FrameFactory):
    fid, ext, dlc, data, seal, remote, fd = spec
    data = bytearray(data)
    if seal:
        data = factory._sealed(fid, data)
    msg = can.Message(arbitration_id=fid, is_extended_id=ext and fid > 0x7FF, dlc=dlc,
                      data=data, is_remote_frame=remote and not fd and not seal,
                      is_fd=fd and not seal)
    factory.now += 0.001
    return msg, factory.now


def _run_fuzz(examples: int, batch: int) -> collections.Counter:
    tally: collections.Counter = collections.Counter()

    @settings(max_examples=examples, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(
        seed=st.integers(0, 2**64 - 1),
        config=st.sampled_from(sorted(RX_CONFIGS)),
        drawn=st.lists(_drawn_frame, max_size=12),
    )
    def run(seed, config, drawn):
        factory = FrameFactory(random.Random(seed))
        rx = Receiver(messages=RX_CONFIGS[config])
        frames = [_build(spec, factory) for spec in drawn]
        frames += [factory.next() for _ in range(batch)]
        _check_frames(rx, frames, tally)
        tally["frames"] += len(frames)

    run()
    return tally


def test_fuzz_feed_never_raises_and_counts_add_up():
    tally = _run_fuzz(examples=110, batch=1000)
    assert tally["frames"] >= 100_000
    # the generator really exercises every path
    for kind in (*ERROR_KINDS, "accepted", "ignored", "held"):   # held: the E2E recovery path
        assert tally[kind] > 0, kind
    assert sum(v for k, v in tally.items() if k != "frames") == tally["frames"]


@pytest.mark.slow
def test_fuzz_million_frames(request):
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow: run with -m slow")
    tally = _run_fuzz(examples=1000, batch=1000)
    assert tally["frames"] >= 1_000_000
    for kind in (*ERROR_KINDS, "accepted", "ignored"):
        assert tally[kind] > 0, kind


# -- speed and docs ----------------------------------------------------------------


def test_feed_is_fast_enough_for_1000_frames_per_tick():
    enc = Encoder()
    rx = Receiver(messages=TCM_RX)
    frames = [enc.encode(name, {}, 0.0) for _ in range(200) for name in TCM_RX]
    start = time.perf_counter()
    for i, frame in enumerate(frames):
        rx.feed(frame, i * 1e-5)
    per_1000 = (time.perf_counter() - start) / len(frames) * 1000
    assert rx.accepted == len(frames)
    assert per_1000 < 0.1, f"{per_1000 * 1e3:.1f} ms per 1000 frames"


@pytest.mark.parametrize("module", ["dbc", "dbc.codec", "dbc.encoder", "dbc.crc", "dbc.database"])
def test_docstring_examples(module):
    import importlib

    result = doctest.testmod(importlib.import_module(module))
    assert result.attempted > 0
    assert result.failed == 0
