"""The shipped HS-CAN contract (``dct_hscan.dbc``) and small queries on it.

>>> db = load_database()
>>> db.get_message_by_name("TCM_Status").frame_id
416
>>> load_database() is db          # cached
True
>>> cycle_time_s("ECM_EngineTemp")
0.1
>>> "ECM_EngineData" in messages_received_by("TCM")
True
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

__all__ = [
    "DBC_RESOURCE",
    "DBC_FILE",
    "load_database",
    "cycle_time_s",
    "messages_sent_by",
    "messages_received_by",
    "e2e_signal_names",
    "initial_raw",
    "VIRTUAL_TIME_MESSAGES",
]

#: the messages of virtual time only (one per tick, no cycle time); never on the bus in lockstep or
#: real time
VIRTUAL_TIME_MESSAGES = ("HIL_SimClock", "TCM_SimAck")

#: File name of the contract inside the ``dbc`` package.
DBC_RESOURCE = "dct_hscan.dbc"

_PACKAGE = __package__ or "dbc"
_RESOURCE = resources.files(_PACKAGE).joinpath(DBC_RESOURCE)

#: Filesystem path of the shipped DBC (package data).
DBC_FILE: Path = Path(str(_RESOURCE))

#: The DBC text encoding cantools assumes for ``.dbc`` files.
_DBC_ENCODING = "cp1252"


@lru_cache(maxsize=1)
def load_database() -> Database:
    """The shipped DBC, parsed by cantools with ``strict=True``; cached.

    The same object is returned on every call: treat it as read-only.
    """
    text = _RESOURCE.read_text(encoding=_DBC_ENCODING)
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert isinstance(db, Database)
    return db


def _db(db: Database | None) -> Database:
    return load_database() if db is None else db


def cycle_time_s(message: str, db: Database | None = None) -> float:
    """Cycle time of ``message`` from ``GenMsgCycleTime`` in seconds.

    Returns 0.0 for a message without a cycle time (event-driven).
    """
    ms = _db(db).get_message_by_name(message).cycle_time
    return 0.0 if not ms else ms / 1000.0


def messages_sent_by(node: str, db: Database | None = None) -> tuple[str, ...]:
    """Names of the messages whose sender is ``node``, in DBC order.

    >>> messages_sent_by("GSM")
    ('GSM_Lever',)
    """
    return tuple(m.name for m in _db(db).messages if node in m.senders)


def messages_received_by(node: str, db: Database | None = None) -> tuple[str, ...]:
    """Names of the messages with at least one signal received by ``node``.

    >>> messages_received_by("ECM")
    ('TCM_TorqueRequest', 'TCM_Status')
    """
    return tuple(m.name for m in _db(db).messages if node in m.receivers)


def e2e_signal_names(message: Message) -> tuple[str | None, str | None]:
    """``(crc_signal, counter_signal)`` names of ``message`` (``None`` if absent).

    The CRC is the signal named ``*_CRC`` and the alive counter the one named
    ``*_Counter``.  Their layout is fixed by the contract (CRC bits 0..7,
    counter bits 8..11, Intel, unsigned, unscaled); a signal with such a name
    elsewhere raises ``ValueError``.
    """
    crc = counter = None
    for sig in message.signals:
        if sig.name.endswith("_CRC"):
            _require_layout(message, sig, 0, 8)
            crc = sig.name
        elif sig.name.endswith("_Counter"):
            _require_layout(message, sig, 8, 4)
            counter = sig.name
    return crc, counter


def _require_layout(message: Message, sig: Signal, start: int, length: int) -> None:
    if (
        sig.start != start
        or sig.length != length
        or sig.byte_order != "little_endian"
        or sig.is_signed
        or sig.is_float
        or sig.scale != 1
        or sig.offset != 0
    ):
        raise ValueError(
            f"{message.name}.{sig.name}: expected an unsigned unscaled Intel signal "
            f"at bit {start} with length {length}"
        )


def initial_raw(signal: Signal, db: Database | None = None) -> int | float:
    """Raw initial value of ``signal``.

    ``GenSigStartValue`` of the signal if given, else the attribute's
    ``BA_DEF_DEF_`` default (cantools leaves ``Signal.initial`` as ``None`` in
    that case), else 0.
    """
    if signal.raw_initial is not None:
        return signal.raw_initial
    default = 0
    dbc = getattr(_db(db), "dbc", None)
    if dbc is not None and dbc.attribute_definitions:
        definition = dbc.attribute_definitions.get("GenSigStartValue")
        if definition is not None and definition.default_value is not None:
            default = definition.default_value
    return default
