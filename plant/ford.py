"""Ford CGEA 1.2 PT-CAN bus profile of the plant (``PlantNode(profile="ford")``).

In this profile the plant plays the engine, brake and steering modules of a Ford CGEA 1.2
powertrain CAN as a Ford TCM expects them, with the message and signal definitions of
``opendbc/dbc/ford_cgea1_2_ptcan_2011.dbc`` from the optional ``opendbc`` package (``pip install
"dct-hil[ford]"``; the file is found through ``importlib.resources``, never copied into this
repository). The transmission side -- the clutch and synchronizer actuators, the speed sensors
and the lever, which in a 6DCT250 car are wires to the TCM -- stays on our HIL I/O frames of
``dct_hscan.dbc`` (``TCM_ClutchCmd`` in; ``HIL_ShaftSpeeds``, ``HIL_ActuatorFeedback``,
``GSM_Lever`` out), unchanged. Our own TCM does not run in this profile: it reads
``ECM_EngineData``/``ABS_VehicleData``, which the Ford profile does not send.

What the opendbc DBC really contains (and so what this module can take from it): message ids,
names, signal layouts (all Motorola / big-endian, unsigned), scale, offset and unit. It has **no**
``GenMsgCycleTime`` (cycle times), no ``VAL_`` tables, no senders (every node is ``XXX``), no
ranges (every signal ``[0|0]``) and no counter or checksum algorithm. Hence:

* cycle times come from opendbc's ``ford_lincoln_base_pt.dbc`` where that newer Ford DBC has a
  message of the same name, and are our choice otherwise (:attr:`MessageMap.cycle_source`);
* enumerations (quality factors ``*_D_Qf`` = 3 "OK", ``BpedDrvAppl_D_Actl`` 1/2) follow the
  ``VAL_`` tables of that same sister DBC;
* values are saturated to the raw bit field (the only range the DBC gives);
* alive counters (``*_No_Cnt``) and checksums (``*_No_Cs``) are left at 0: neither this DBC nor
  opendbc's packer defines how to compute them for this bus;
* every signal of a sent message that the table does not map carries physical 0 (the raw value
  nearest to it: ``PrplWhlTot_Tq_LimMn`` 0 N m, not the raw-0 value -131072 N m); the DBC defines
  no initial values.

The mapping is a table (:data:`TX_MAP`, in :mod:`plant.ford_map`): Ford signal name -> function
of the plant state in SI units (:class:`PlantState`), converted to the Ford signal's unit at the
boundary. ``docs/ford_profile.md`` shows the same table. This module holds the access to the
opendbc DBC, the encoder and :class:`FordProfile`, and re-exports the table.

>>> [m.message for m in TX_MAP][:2]
['EngVehicleSpThrottle_CG1', 'TorqueDataEngFlags']
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database, Message

from dbc.enums import TorqueRequestMode

from .ford_map import (
    DCT_MESSAGES_KEPT,
    MS_TO_KPH,
    RX_MAP,
    RX_TIMEOUT_CYCLES,
    TX_MAP,
    MessageMap,
    PlantState,
    RxMap,
    SignalMap,
    plant_state,
)

__all__ = [
    "FORD_DBC_NAME", "DCT_MESSAGES_KEPT", "FordDbcUnavailable", "ford_dbc_path", "load_ford_database",
    "PlantState", "SignalMap", "MessageMap", "RxMap", "TX_MAP", "RX_MAP", "FordEncoder", "FordProfile",
    "plant_state", "MS_TO_KPH", "RX_TIMEOUT_CYCLES",
]

#: file of the Ford CGEA 1.2 PT-CAN definition inside the ``opendbc`` package
FORD_DBC_NAME = "ford_cgea1_2_ptcan_2011.dbc"


class FordDbcUnavailable(ImportError):
    """The optional ``opendbc`` package (or the Ford DBC inside it) is not installed."""


def ford_dbc_path() -> Path:
    """Path of ``ford_cgea1_2_ptcan_2011.dbc`` in the installed ``opendbc`` package."""
    try:
        root = resources.files("opendbc")
    except ModuleNotFoundError:
        raise FordDbcUnavailable(
            "the Ford profile needs the optional package opendbc (pip install 'dct-hil[ford]')") from None
    res = root.joinpath("dbc", FORD_DBC_NAME)
    if not res.is_file():
        raise FordDbcUnavailable(f"the installed opendbc package has no dbc/{FORD_DBC_NAME} ({root})")
    return Path(str(res))


@lru_cache(maxsize=1)
def load_ford_database() -> Database:
    """The opendbc Ford CGEA 1.2 PT-CAN DBC through cantools (``strict=True``); cached, read-only."""
    db = cantools.database.load_file(str(ford_dbc_path()), database_format="dbc", strict=True)
    assert isinstance(db, Database)
    return db



# --------------------------------------------------------------------------
# codec
# --------------------------------------------------------------------------

class FordEncoder:
    """Frames of the Ford DBC through cantools: physical values -> raw, saturated to the bit field.

    Signals not given, NaN and inf carry physical 0 (the raw value nearest to it, within the bit
    field; the DBC defines no initial values). Saturated or replaced values are counted in
    :attr:`saturations` (message -> count).

    >>> enc = FordEncoder()
    >>> f = enc.encode("EngVehicleSpThrottle_CG1", {"EngAout_N_Actl": 812.0}, 0.0)
    >>> enc.db.decode_message(f.arbitration_id, f.data)["EngAout_N_Actl"]
    812
    >>> enc.db.decode_message(f.arbitration_id, f.data)["ApedPos_PcRate_ActlArb"]   # not given: 0
    0.0
    """

    def __init__(self, db: Database | None = None) -> None:
        self.db = load_ford_database() if db is None else db
        self.saturations: dict[str, int] = {}

    def encode(self, message: str, values: dict[str, float], timestamp_s: float) -> can.Message:
        msg: Message = self.db.get_message_by_name(message)
        raw: dict[str, int] = {}
        replaced = 0
        for sig in msg.signals:
            lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed \
                else (0, (1 << sig.length) - 1)
            v = values.get(sig.name)
            x = 0.0 if v is None else float(v)
            if not math.isfinite(x):
                x = 0.0
                replaced += 1
            r = round((x - sig.offset) / sig.scale)
            if r < lo or r > hi:
                r = lo if r < lo else hi
                if v is not None:
                    replaced += 1
            raw[sig.name] = int(r)
        unknown = set(values) - {s.name for s in msg.signals}
        if unknown:
            raise KeyError(f"{message}: unknown signal(s) {sorted(unknown)}")
        if replaced:
            self.saturations[message] = self.saturations.get(message, 0) + replaced
        data = msg.encode(raw, scaling=False, padding=False, strict=False)
        return can.Message(timestamp=timestamp_s, arbitration_id=msg.frame_id, is_extended_id=False,
                           dlc=msg.length, data=data)


@dataclass
class _Rx:
    rx: RxMap
    frame_id: int
    timeout_s: float
    values: dict[str, float] | None = None
    last_rx_s: float | None = None
    accepted: int = 0


class FordProfile:
    """The Ford side of a :class:`plant.node.PlantNode` in the ``ford`` profile.

    ``feed(frame, now_s)`` takes the Ford TCM's frames (True when the id is a Ford one),
    ``torque_request(now_s)`` turns ``TransData_1_CG1`` into our torque request,
    ``due_frames(now_s, node)`` sends the :data:`TX_MAP` messages at their cycle times.
    """

    def __init__(self, db: Database | None = None) -> None:
        self.db = load_ford_database() if db is None else db
        self.encoder = FordEncoder(self.db)
        self._next_ms = {m.message: 0 for m in TX_MAP}
        self._rx: dict[int, _Rx] = {}
        for r in RX_MAP:
            fid = self.db.get_message_by_name(r.message).frame_id
            self._rx[fid] = _Rx(r, fid, RX_TIMEOUT_CYCLES * r.cycle_ms / 1000.0)
        self._ford_ids = frozenset(m.frame_id for m in self.db.messages)
        self._by_name = {r.rx.message: r for r in self._rx.values()}
        self.rx_errors = 0
        self.frames_sent = 0
        self._last_pedal: tuple[float, float] | None = None
        self.pedal_rate_1_s = 0.0

    # ---- what the Ford TCM sends ------------------------------------------------------------
    def feed(self, frame: can.Message, now_s: float) -> bool:
        """Take ``frame`` if it has a Ford id (True), else leave it to our receiver (False)."""
        if frame.is_extended_id or frame.arbitration_id not in self._ford_ids:
            return False
        r = self._rx.get(frame.arbitration_id)
        if r is None:                       # another Ford message: not for the plant
            return True
        msg = self.db.get_message_by_frame_id(frame.arbitration_id)
        if frame.is_remote_frame or frame.is_error_frame or len(frame.data) != msg.length:
            self.rx_errors += 1
            return True
        try:
            r.values = msg.decode(bytes(frame.data), decode_choices=False, scaling=True)
        except Exception:                   # noqa: BLE001 - never raise on bus input
            self.rx_errors += 1
            return True
        r.last_rx_s = now_s
        r.accepted += 1
        return True

    def value(self, message: str, now_s: float) -> dict[str, float] | None:
        """Last values of a received Ford message, None if never received or timed out."""
        r = self._by_name[message]
        if r.values is None or r.last_rx_s is None or now_s - r.last_rx_s > r.timeout_s + 1e-9:
            return None
        return r.values

    @property
    def tcm(self) -> dict[str, dict[str, float] | None]:
        """Last values of every Ford TCM message read (None: never received), regardless of age."""
        return {name: r.values for name, r in self._by_name.items()}

    def torque_request(self, now_s: float) -> tuple[int, float]:
        """``(TorqueRequestMode, net crank torque)`` from ``TransData_1_CG1``."""
        v = self.value("TransData_1_CG1", now_s)
        if v is None:
            return int(TorqueRequestMode.NONE), 0.0
        return int(TorqueRequestMode.LIMIT), float(min(v["TrnAin_Tq_RqFstMx"], v["TrnAin_Tq_RqSlwMxPrs"]))

    # ---- what the plant sends ---------------------------------------------------------------
    def _pedal_rate(self, now_s: float, pedal: float) -> float:
        last = self._last_pedal
        if last is not None and now_s > last[0]:
            self.pedal_rate_1_s = (pedal - last[1]) / (now_s - last[0])
        self._last_pedal = (now_s, pedal)
        return self.pedal_rate_1_s

    def due_frames(self, now_s: float, node: Any) -> list[can.Message]:
        now_ms = int(round(now_s * 1000))
        rate = self._pedal_rate(now_s, float(node.driver_now.app))
        state: PlantState | None = None
        out = []
        for m in TX_MAP:
            nxt = self._next_ms[m.message]
            if now_ms < nxt:
                continue
            if state is None:
                state = plant_state(node, rate)
            out.append(self.encoder.encode(m.message, self.signals(m, state), now_s))
            self._next_ms[m.message] = nxt + m.cycle_ms * max(1, (now_ms - nxt) // m.cycle_ms + 1)
        self.frames_sent += len(out)
        return out

    @staticmethod
    def signals(m: MessageMap, state: PlantState) -> dict[str, float]:
        """Physical values (Ford units) of the mapped signals of ``m``."""
        values: dict[str, float] = {s.signal: s.fn(state) for s in m.signals}
        values.update(m.constants)
        return values
