"""The shipped DBC is a consistent HS-CAN contract.

Checked against two independent parsers (cantools and canmatrix) and the raw
file text.
"""

from __future__ import annotations

import math
import re
import warnings

import cantools
import pytest

from dbc import DBC_FILE, load_database
from dbc.database import initial_raw

NODES = {"ECM", "ABS", "GSM", "TCM", "HIL_IO"}
SLOW_MESSAGES = {"ECM_EngineTemp"}  # not control-relevant
#: sent once per tick of virtual time only, never on a timer: no cycle time
EVENT_MESSAGES = {"HIL_SimClock", "TCM_SimAck"}
CONTROL_CYCLE_MS = 10

DB = load_database()
TEXT = DBC_FILE.read_text(encoding="cp1252")


def _load_canmatrix():
    import canmatrix.formats

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return canmatrix.formats.loadp_flat(str(DBC_FILE))


CM = _load_canmatrix()
MESSAGES = [m.name for m in DB.messages]


def _e2e(msg):
    return {s.name for s in msg.signals if s.name.endswith(("_CRC", "_Counter"))}


def _initial_phys(sig):
    return initial_raw(sig) * sig.scale + sig.offset


# -- loading ----------------------------------------------------------------


def test_dbc_file_is_package_data():
    assert DBC_FILE.name == "dct_hscan.dbc"
    assert DBC_FILE.is_file()
    assert DBC_FILE.parent.name == "dbc"


def test_load_database_is_cached_and_strict():
    assert load_database() is DB
    # an independent strict load of the path gives the same contract
    other = cantools.database.load_file(str(DBC_FILE), strict=True)
    assert [(m.name, m.frame_id) for m in other.messages] == [
        (m.name, m.frame_id) for m in DB.messages
    ]
    assert len(DB.messages) == 11       # 9 of the powertrain, HIL_SimClock and TCM_SimAck of virtual time


def test_canmatrix_loads_without_errors():
    assert not CM.load_errors
    assert len(CM.frames) == len(DB.messages)


# -- cantools and canmatrix agree ---------------------------------------------


def test_same_messages_in_cantools_and_canmatrix():
    assert sorted(f.name for f in CM.frames) == sorted(MESSAGES)
    for msg in DB.messages:
        frame = CM.frame_by_name(msg.name)
        assert frame.arbitration_id.id == msg.frame_id, msg.name
        assert bool(frame.arbitration_id.extended) == msg.is_extended_frame, msg.name
        assert frame.size == msg.length, msg.name
        assert sorted(frame.transmitters) == sorted(msg.senders), msg.name
        assert int(frame.cycle_time) == (msg.cycle_time or 0), msg.name
        assert int(frame.attributes.get("GenMsgCycleTime", 0)) == (msg.cycle_time or 0), msg.name


@pytest.mark.parametrize("name", MESSAGES)
def test_same_signals_in_cantools_and_canmatrix(name):
    msg = DB.get_message_by_name(name)
    frame = CM.frame_by_name(name)
    assert [s.name for s in frame.signals] == [s.name for s in msg.signals]
    for sig in msg.signals:
        cms = frame.signal_by_name(sig.name)
        where = f"{name}.{sig.name}"
        assert cms.is_little_endian == (sig.byte_order == "little_endian"), where
        assert cms.start_bit == sig.start, where
        assert cms.size == sig.length, where
        assert cms.is_signed == sig.is_signed, where
        assert float(cms.factor) == pytest.approx(sig.scale, rel=1e-12), where
        assert float(cms.offset) == pytest.approx(sig.offset, rel=1e-12, abs=1e-12), where
        assert float(cms.min) == pytest.approx(sig.minimum, rel=1e-12, abs=1e-12), where
        assert float(cms.max) == pytest.approx(sig.maximum, rel=1e-12, abs=1e-12), where
        assert (cms.unit or None) == (sig.unit or None), where
        assert sorted(cms.receivers) == sorted(sig.receivers), where
        assert float(cms.initial_value) == pytest.approx(_initial_phys(sig), abs=1e-9), where
        cm_choices = {int(k): str(v) for k, v in (cms.values or {}).items()}
        ct_choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        assert cm_choices == ct_choices, where


# -- the contract itself ------------------------------------------------------


def test_nodes():
    assert {n.name for n in DB.nodes} == NODES
    assert {e.name for e in CM.ecus} == NODES


@pytest.mark.parametrize("name", MESSAGES)
def test_message_frame_format(name):
    msg = DB.get_message_by_name(name)
    assert not msg.is_extended_frame
    assert 0 <= msg.frame_id <= 0x7FF
    assert msg.length == 8
    assert not msg.is_fd
    assert not msg.is_multiplexed()
    assert len(msg.senders) == 1 and msg.senders[0] in NODES
    if name in EVENT_MESSAGES:
        assert msg.cycle_time is None and msg.send_type == "Event"
    else:
        assert msg.cycle_time is not None and msg.cycle_time > 0
    assert msg.receivers, "nobody receives it"
    assert msg.receivers <= NODES
    assert msg.senders[0] not in msg.receivers


def test_unique_ids_and_names():
    assert len({m.frame_id for m in DB.messages}) == len(DB.messages)
    signal_names = [s.name for m in DB.messages for s in m.signals]
    assert len(set(signal_names)) == len(signal_names)


@pytest.mark.parametrize("name", MESSAGES)
def test_crc_and_counter_layout(name):
    msg = DB.get_message_by_name(name)
    crcs = [s for s in msg.signals if s.name.endswith("_CRC")]
    counters = [s for s in msg.signals if s.name.endswith("_Counter")]
    assert len(crcs) == 1 and len(counters) == 1
    crc, counter = crcs[0], counters[0]
    prefix = crc.name[: -len("_CRC")]
    assert prefix and counter.name == f"{prefix}_Counter"
    assert (crc.start, crc.length) == (0, 8)
    assert (counter.start, counter.length) == (8, 4)
    for sig, top in ((crc, 255), (counter, 15)):
        assert sig.byte_order == "little_endian"
        assert not sig.is_signed and not sig.is_float
        assert (sig.scale, sig.offset) == (1, 0)
        assert (sig.minimum, sig.maximum) == (0, top)
        assert not sig.choices


@pytest.mark.parametrize("name", MESSAGES)
def test_signals_fit_and_do_not_overlap(name):
    msg = DB.get_message_by_name(name)
    used = 0
    for sig in msg.signals:
        assert sig.byte_order == "little_endian", "the contract is Intel only"
        assert sig.length >= 1
        assert sig.start + sig.length <= 8 * msg.length, sig.name
        mask = ((1 << sig.length) - 1) << sig.start
        assert used & mask == 0, f"{sig.name} overlaps another signal"
        used |= mask


@pytest.mark.parametrize("name", MESSAGES)
def test_every_signal_has_unit_or_value_table(name):
    msg = DB.get_message_by_name(name)
    e2e = _e2e(msg)
    for sig in msg.signals:
        if sig.name in e2e or sig.length == 1:
            continue
        assert sig.unit or sig.choices, f"{name}.{sig.name} has neither unit nor VAL_"


def test_one_bit_signals_are_plain_flags():
    for msg in DB.messages:
        for sig in msg.signals:
            if sig.length == 1:
                assert (sig.scale, sig.offset, sig.minimum, sig.maximum) == (1, 0, 0, 1)
                assert not sig.is_signed


def test_value_tables_in_file_have_choices():
    in_file = {
        (int(fid), sig)
        for fid, sig in re.findall(r"^VAL_\s+(\d+)\s+(\w+)\s", TEXT, flags=re.M)
    }
    assert in_file, "the DBC has VAL_ tables"
    with_choices = {
        (m.frame_id, s.name) for m in DB.messages for s in m.signals if s.choices
    }
    assert with_choices == in_file
    with_values = {
        (f.arbitration_id.id, s.name) for f in CM.frames for s in f.signals if s.values
    }
    assert with_values == in_file


@pytest.mark.parametrize("name", MESSAGES)
def test_value_table_entries_are_in_range(name):
    for sig in DB.get_message_by_name(name).signals:
        for raw in sig.choices or {}:
            phys = raw * sig.scale + sig.offset
            assert sig.minimum <= phys <= sig.maximum, f"{sig.name}={raw}"


@pytest.mark.parametrize("name", MESSAGES)
def test_initial_values_in_range(name):
    for sig in DB.get_message_by_name(name).signals:
        phys = _initial_phys(sig)
        assert sig.minimum <= phys <= sig.maximum, f"{sig.name} initial {phys}"
        if sig.initial is not None:  # cantools' own physical initial agrees
            initial = getattr(sig.initial, "value", sig.initial)
            if isinstance(sig.initial, (int, float)):
                assert sig.initial == pytest.approx(phys)
            else:  # a NamedSignalValue carries the raw value
                assert initial == initial_raw(sig)


@pytest.mark.parametrize("name", MESSAGES)
def test_physical_range_is_representable(name):
    """[min, max] lies on the raw grid and inside the bit field."""
    for sig in DB.get_message_by_name(name).signals:
        if sig.is_signed:
            raw_lo, raw_hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
        else:
            raw_lo, raw_hi = 0, (1 << sig.length) - 1
        for phys in (sig.minimum, sig.maximum):
            raw = (phys - sig.offset) / sig.scale
            assert abs(raw - round(raw)) < 1e-6, f"{sig.name} limit {phys} off grid"
            assert raw_lo <= round(raw) <= raw_hi, f"{sig.name} limit {phys} unencodable"
        assert sig.minimum < sig.maximum


def test_baudrate_and_bus_attributes():
    attrs = DB.dbc.attributes
    assert attrs["Baudrate"].value == 500000
    assert int(CM.attributes["Baudrate"]) == 500000
    assert attrs["BusType"].value == "CAN"
    assert attrs["ChecksumAlgorithm"].value == "CRC8_SAE_J1850"


@pytest.mark.parametrize("name", MESSAGES)
def test_cycle_times(name):
    msg = DB.get_message_by_name(name)
    if name in EVENT_MESSAGES:
        assert msg.cycle_time is None
    elif name in SLOW_MESSAGES:
        assert msg.cycle_time > CONTROL_CYCLE_MS
    else:
        assert msg.cycle_time == CONTROL_CYCLE_MS


def test_all_slow_messages_exist():
    assert SLOW_MESSAGES <= set(MESSAGES)
    assert EVENT_MESSAGES <= set(MESSAGES)


def test_virtual_time_ids_are_above_the_plants_and_below_diagnostics():
    """HIL_SimClock loses arbitration to every frame of its tick; both stay out of 0x700-0x7FF."""
    clock, ack = (DB.get_message_by_name(n).frame_id for n in ("HIL_SimClock", "TCM_SimAck"))
    others = [m.frame_id for m in DB.messages if m.name not in EVENT_MESSAGES]
    assert max(others) < clock < ack < 0x700


def test_database_comment_names_the_checksum():
    match = re.search(r'^CM_\s+"(.*?)";', TEXT, flags=re.M | re.S)
    assert match, "the DBC has a database comment"
    comment = " ".join(match.group(1).split())
    for needle in (
        "CRC-8 SAE J1850",
        "0x1D",
        "initial value 0xFF",
        "final XOR 0xFF",
        "not reflected",
        "0x4B",
        "low byte first",
        "bytes 1..7",
        "modulo 16",
        "500 kbit/s",
        "11-bit",
    ):
        assert needle in comment, needle
    assert re.search(r"more than 3 cycle times", comment)


def test_comment_check_value_matches_implementation():
    from dbc import crc8_sae_j1850

    match = re.search(r"check value (0x[0-9A-Fa-f]{2}) for ASCII (\w+)", TEXT)
    assert match
    assert crc8_sae_j1850(match.group(2).encode()) == int(match.group(1), 16)


def test_counter_and_crc_fill_bits_0_to_11():
    """Signals other than CRC/counter start at bit 12 or later."""
    for msg in DB.messages:
        e2e = _e2e(msg)
        for sig in msg.signals:
            if sig.name not in e2e:
                assert sig.start >= 12, f"{msg.name}.{sig.name}"


def test_cycle_time_is_finite_and_ms():
    for msg in DB.messages:
        if msg.name not in EVENT_MESSAGES:
            assert isinstance(msg.cycle_time, int) and math.isfinite(msg.cycle_time)
