"""docs/byo_tcm.md against the code it describes: the CRC worked example re-made by our codec,
the clutch and actuator figures from plant/params.toml and the plant's friction law, the start-up
constants, the virtual-time rule as the DBC's comments give it, and the TCM_Status table against
the trace's status columns. A change to any of them fails here until the page says it too."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from dbc import Encoder, load_database
from dbc.crc import CRC8_INIT, CRC8_TABLE, CRC8_XOR_OUT, crc8_sae_j1850, data_id_bytes, frame_crc

DOC = Path(__file__).resolve().parents[1] / "docs" / "byo_tcm.md"


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text(encoding="utf-8")


def _section(doc: str, title: str) -> str:
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", doc, re.M | re.S)
    assert m, f"docs/byo_tcm.md has no section '## {title}'"
    return m.group(1)


def _hexes(text: str) -> list[int]:
    return [int(h, 16) for h in text.split()]


# ---- the CRC worked example ------------------------------------------------------------------------
def _example(doc: str) -> dict[str, str]:
    sec = _section(doc, "CRC worked example")
    block = re.search(r"```text\n(.*?)```", sec, re.S)
    assert block, "the CRC example's text block"
    return {k: v.strip() for k, v in (re.split(r"\s{2,}", ln.strip(), maxsplit=1)
                                      for ln in block.group(1).splitlines() if ln.strip())}


def test_the_crc_example_is_the_frame_our_encoder_makes(doc):
    ex = _example(doc)
    signals = {k: float(v) for k, v in (kv.split("=") for kv in ex["signals"].split())}
    counter = int(ex["counter"])
    enc = Encoder()
    for _ in range(counter):                 # the encoder's counter starts at 0
        enc.encode("TCM_ClutchCmd", signals, 0.0)
    m = enc.encode("TCM_ClutchCmd", signals, 0.0)
    assert m.arbitration_id == 0x080 and m.data[1] & 0x0F == counter
    assert bytes(m.data) == bytes(_hexes(ex["frame"]))
    decoded = load_database().decode_message(m.arbitration_id, m.data, decode_choices=False)
    assert {k: decoded[k] for k in signals} == signals

    crc_input = data_id_bytes(0x080) + bytes(m.data[1:])
    assert crc_input == bytes(_hexes(ex["CRC input"]))
    reg, regs = CRC8_INIT, []
    for b in crc_input:
        reg = CRC8_TABLE[reg ^ b]
        regs.append(reg)
    assert regs == _hexes(ex["CRC register"])
    assert ex["CRC"] == f"{reg:02x} xor {CRC8_XOR_OUT:02x} = {reg ^ CRC8_XOR_OUT:02x}"
    assert reg ^ CRC8_XOR_OUT == m.data[0] == frame_crc(0x080, m.data)
    text, value = ex["check"].split(" -> ")
    assert crc8_sae_j1850(text.encode("ascii")) == int(value, 16) == 0x4B


def test_the_byte_table_is_the_example_frame(doc):
    sec = _section(doc, "CRC worked example")
    rows = re.findall(r"^\| (\d) \| 0x([0-9A-F]{2}) \|", sec, re.M)
    assert [int(i) for i, _ in rows] == list(range(8))
    assert bytes(int(v, 16) for _, v in rows) == bytes(_hexes(_example(doc)["frame"]))
    assert "polynomial 0x1D, initial value 0xFF, final XOR 0xFF" in sec and "0x4B" in sec


# ---- clutch torque and the actuator limits ---------------------------------------------------------
def test_clutch_torque_per_newton_and_limits_are_the_plants(doc):
    from plant.kernel import P_RM, P_Z
    from plant.kernel_clutch import mu_dyn
    from plant.params import derived_figures, load_params
    from plant.physics import RPM_PER_RAD_S, pack_params
    ps = load_params()
    sec = " ".join(_section(doc, "Clutch torque and the actuator limits").split())   # line breaks as spaces
    p, _, _ = pack_params(ps)
    rm, z = p[P_RM], p[P_Z]
    der = derived_figures(ps)
    static = ps["clutch.mu_static"] * rm * z                  # eq. 3.14, as plant/kernel_step.py has it
    coulomb = ps["clutch.mu_coulomb"] * rm * z
    assert der["clutch_capacity_per_force_nm_n"] == pytest.approx(static, abs=1e-6)   # dct-hil params says so
    mu = getattr(mu_dyn, "py_func", mu_dyn)
    assert mu(p, 0.0) * rm * z == pytest.approx(static)          # no slip: the static figure
    for figure in (f"R_m is {rm:.4f} m", f"R_o {ps['clutch.outer_radius_m']:.3f} m",
                   f"R_i {ps['clutch.inner_radius_m']:.3f} m", f"Z = {ps['clutch.friction_surfaces']:g} facings",
                   f"| mu_static {ps['clutch.mu_static']:.2f} | {static:.4f} |",
                   f"| mu_coulomb {ps['clutch.mu_coulomb']:.2f} | {coulomb:.4f} |",
                   f"{mu(p, 100 / RPM_PER_RAD_S) * rm * z:.4f} N m/N at 100 rpm",
                   f"{mu(p, 1000 / RPM_PER_RAD_S) * rm * z:.4f} at 1000 rpm",
                   f"up to {round(100 * (1 - coulomb / static))} % less torque",
                   f"{ps['clutch.actuator_force_max_n']:.0f} N ({der['clutch_capacity_at_max_force_nm']:.0f} N m locked)",
                   f"rise {ps['clutch.actuator_rise_rate_n_s']:.0f} N/s, fall {ps['clutch.actuator_fall_rate_n_s']:.0f} N/s",
                   f"{ps['gearbox.sync_force_max_n']:.0f} N full force ({ps['gearbox.sync_torque_nm']:.0f} N m",
                   f"below {ps['gearbox.sync_open_force_n']:.0f} N"):
        assert figure in sec, figure
    cmd = load_database().get_message_by_name("TCM_ClutchCmd")
    c1, sf = cmd.get_signal_by_name("ClutchForceC1Setpoint"), cmd.get_signal_by_name("SyncForceP1")
    assert f"0-{c1.maximum:.0f} N in {c1.scale:g} N" in sec
    assert f"0-{sf.maximum:.0f} N in {sf.scale:g} N" in sec


# ---- start-up, bus commands -------------------------------------------------------------------------
def test_start_up_constants_and_the_namespace_setup(doc):
    from hil.rig.buses import NETNS_SETUP
    from hil.rig.rt_options import TCM_SETTLE_S, WAIT_TCM_S
    sec = _section(doc, "Before a scenario starts")
    assert f"{TCM_SETTLE_S:g} s (`TCM_SETTLE_S`)" in sec and f"{WAIT_TCM_S:g} s (`WAIT_TCM_S`)" in sec
    assert NETNS_SETUP in _section(doc, "Command lines")


# ---- the virtual-time rule ---------------------------------------------------------------------------
def test_the_virtual_time_rule_is_the_dbcs_word_for_word(doc):
    from hil.rig import virtual_time as vt
    db = load_database()
    sec = _section(doc, "Virtual time")
    flat = " ".join(sec.split())
    assert f"waits up to {vt.WAIT_TCM_S:g} s for the first TCM_SimAck" in flat
    assert f"({vt.TCM_TIMEOUT_S:g} s of wall time by default)" in flat
    quoted = {}
    for para in re.split(r"^>\s*$", sec, flags=re.M):
        lines = [ln[1:].strip() for ln in para.splitlines() if ln.startswith(">")]
        m = re.match(r"\*\*(\w+)\*\*(?: \([^)]*\))?: (.*)", " ".join(lines))
        if m:
            quoted[m.group(1)] = m.group(2)
    want = {}
    for name in ("HIL_SimClock", "TCM_SimAck"):
        msg = db.get_message_by_name(name)
        want[name] = msg.comment
        assert f"**{name}** (0x{msg.frame_id:03X}, sent by {msg.senders[0]})" in sec
        want.update({s.name: s.comment for s in msg.signals if s.comment})
    assert quoted == want


# ---- the TCM_Status signals the reports read ----------------------------------------------------------
def test_every_status_column_of_the_trace_is_in_the_table(doc):
    from hil.rig.runner import STATUS_COLUMNS, STATUS_TAIL
    sec = _section(doc, "The TCM_Status signals the reports read")
    rows = re.findall(r"^\| ([A-Za-z0-9, /]+) \| ([^|]+) \|", sec, re.M)
    documented = {}
    for signals, columns in rows:
        cols = re.findall(r"`([a-z0-9_]+)`", columns)
        for sig, col in zip(signals.split(", "), cols):
            documented[sig] = col if not col.startswith("_") else None
    expected = dict((sig, col) for col, sig in (*STATUS_COLUMNS, *STATUS_TAIL))
    expected.update(CurrentGear="gear", TargetGear="target_gear", ShiftPhase="shift_phase")
    for sig, col in expected.items():
        assert sig in documented, f"{sig} is missing from the TCM_Status table"
        if documented[sig] is not None:
            assert documented[sig] == col, (sig, documented[sig], col)
