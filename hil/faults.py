"""Fault injection at the bus boundary: it works against any TCM and any plant.

A scenario lists faults per message (``[[faults]]`` tables: ``message``, ``kind``, ``start_s``,
optional ``end_s``). The runner passes every frame a node sends through ``FaultInjector.apply``
before it reaches the bus, so the CAN log shows exactly what the receivers saw.

Kinds:
- ``drop``: the message is not sent (a lost sender, a broken wire);
- ``freeze_counter``: the alive counter stays at the value it had when the fault began, the
  checksum is recomputed so only the counter is wrong (a hung sender task);
- ``bad_checksum``: the CRC byte is inverted.
"""
from __future__ import annotations

from dataclasses import dataclass

import can

from dbc import frame_crc, load_database

KINDS = ("drop", "freeze_counter", "bad_checksum")


class FaultError(ValueError):
    """A fault entry that cannot be used."""


@dataclass(frozen=True)
class Fault:
    message: str
    kind: str
    start_s: float
    end_s: float = float("inf")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


@dataclass
class FaultEvent:
    t_s: float
    message: str
    kind: str
    what: str          # "begin" or "end"


def parse_faults(entries, src: str) -> list[Fault]:
    db = load_database()
    names = {m.name for m in db.messages}
    faults = []
    for i, e in enumerate(entries or []):
        if not isinstance(e, dict):
            raise FaultError(f"{src}: faults[{i}] must be a table")
        msg, kind = e.get("message"), e.get("kind")
        if msg not in names:
            raise FaultError(f"{src}: faults[{i}]: unknown message {msg!r}; the DBC has {', '.join(sorted(names))}")
        if kind not in KINDS:
            raise FaultError(f"{src}: faults[{i}]: kind {kind!r} is not one of {', '.join(KINDS)}")
        try:
            start = float(e["start_s"])
            end = float(e.get("end_s", float("inf")))
        except (KeyError, TypeError, ValueError):
            raise FaultError(f"{src}: faults[{i}]: needs numeric start_s (and end_s if given)") from None
        if end <= start:
            raise FaultError(f"{src}: faults[{i}]: end_s must be after start_s")
        faults.append(Fault(msg, kind, start, end))
    return faults


class FaultInjector:
    def __init__(self, faults: list[Fault]):
        db = load_database()
        self.faults = faults
        self._ids = {f: db.get_message_by_name(f.message).frame_id for f in faults}
        self._frozen: dict[Fault, int] = {}
        self._state: dict[Fault, bool] = {f: False for f in faults}
        self.events: list[FaultEvent] = []
        self.frames_dropped = 0
        self.frames_altered = 0

    def apply(self, frames: list[can.Message], now_s: float) -> list[can.Message]:
        if not self.faults:
            return frames
        for f in self.faults:
            on = f.active(now_s)
            if on != self._state[f]:
                self._state[f] = on
                self.events.append(FaultEvent(now_s, f.message, f.kind, "begin" if on else "end"))
                if not on:
                    self._frozen.pop(f, None)
        out = []
        for m in frames:
            keep = True
            for f in self.faults:
                if not self._state[f] or m.arbitration_id != self._ids[f]:
                    continue
                if f.kind == "drop":
                    keep = False
                    break
                data = bytearray(m.data)
                if f.kind == "freeze_counter":
                    frozen = self._frozen.setdefault(f, data[1] & 0x0F)
                    data[1] = (data[1] & 0xF0) | frozen
                    data[0] = frame_crc(m.arbitration_id, bytes(data))
                elif f.kind == "bad_checksum":
                    data[0] ^= 0xFF
                m = can.Message(arbitration_id=m.arbitration_id, is_extended_id=False, dlc=8, data=bytes(data),
                                timestamp=m.timestamp)
                self.frames_altered += 1
            if keep:
                out.append(m)
            else:
                self.frames_dropped += 1
        return out
