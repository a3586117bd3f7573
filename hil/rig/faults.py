"""Fault injection at the bus boundary: it works against any TCM and any plant.

A scenario lists faults per message or per signal (``[[faults]]`` tables: ``message``, ``kind``,
``start_s``, optional ``end_s``, plus the parameters of the kind); code builds the same thing with
``Fault(message=..., kind=..., start_s=..., end_s=..., **params)``. The runner passes every frame a
node sends through ``FaultInjector.apply(frames, now_s)`` before it reaches the bus (every 10 ms
tick, once per sending node), so the CAN log shows exactly what the receivers saw. A fault is
active for ``start_s <= now_s < end_s``; several faults are applied in the order listed, each to
what the previous ones left (a ``stuck_at`` then a ``delay`` delays the stuck frames).

Kinds (parameters in brackets, ``*`` required):

- ``drop``: the message is not sent (a lost sender, a broken wire);
- ``freeze_counter``: the alive counter stays at the value it had when the fault began, the
  checksum is recomputed so only the counter is wrong (a hung sender task);
- ``bad_checksum``: the CRC byte is inverted;
- ``skip_counter``: the alive counter advances by 2 per frame instead of 1 (CRC recomputed), so a
  receiver sees a counter jump on every frame;
- ``delay`` [``delay_s``\\*]: every frame is held ``delay_s`` and then sent, order kept. Frames sent
  after the fault ended queue behind the held ones (a FIFO drains, it is not overtaken);
- ``jitter`` [``jitter_s``\\*, ``seed`` = 0]: every frame is held an extra time drawn uniformly from
  ``[0, jitter_s]`` by a ``random.Random(seed)`` of its own (same scenario, same frames, same
  bytes), but never released before an earlier frame of the same id: a CAN controller sends one
  mailbox in order;
- ``burst_loss`` [``burst_frames``\\*, ``period_s``\\*]: periodic, deterministic bursts. The fault
  time is cut into windows ``[start_s + n * period_s, start_s + (n + 1) * period_s)``; in each
  window the first ``burst_frames`` frames of the message are dropped, the rest pass. (With
  ``burst_frames`` frames longer than ``period_s`` the loss is continuous.) One clear model rather
  than a random one: a test that needs "3 frames lost, 1 s apart" gets exactly that;
- ``freeze_value`` [``signal``\\*]: the signal keeps the raw value it had in the first frame of the
  fault; every frame is re-encoded with its own counter and a correct CRC, so only the value is
  wrong (a stuck sensor behind a healthy sender);
- ``stuck_at`` [``signal``\\*, ``value``\\*]: the signal is forced to ``value`` (physical, in the
  DBC's unit, on the DBC's raw grid; a value-table name such as ``"R"`` works too), counter and
  CRC correct;
- ``wrong_dlc`` [``dlc`` = 4]: frames are sent with ``dlc`` bytes (0..8, not the message's own
  length): data truncated or zero-padded;
- ``unknown_id_flood`` [``load_pct``\\*, ``frame_id`` = 0x7F0]: 8-byte standard frames with an
  arbitration id that is not in the DBC (checked) are added at ``load_pct`` percent of the
  500 kbit/s bus. An 8-byte standard data frame is 111 bits on the wire with the interframe space
  (the ``47 + 8 * 8`` of ``hil.tools.monitor``) and up to 24 stuff bits (135 bits worst case); we count
  :data:`FRAME_BITS` = 125, the usual figure with typical stuffing, so 100 % is
  :data:`FLOOD_FRAMES_PER_S_AT_100` = 4000 frames/s (30 % is 1200 frames/s, 12 per 10 ms tick).
  The frames are spread over the ticks: by time ``t`` after the start exactly
  ``floor(rate * t)`` have been sent, each tick's share after that tick's frames, with the
  tick's timestamp; the data bytes are a little-endian frame count. ``message`` is not needed.
  Flood frames ride with the rig's frames (the first ``apply`` of a tick carrying a frame not sent
  by the :data:`DUT_NODE`), so they reach the TCM under test; with ``message`` given they ride
  with that message's frames instead. The node whose bus instance sends them does not hear them
  (python-can does not echo a bus's own frames).

Delayed frames take as timestamp the moment they are released (their own timestamp moved by the
hold time), since that is when receivers see them. They are released by the first ``apply`` at
or after their due time that carries frames of the same sender (ids seen together in one
``apply`` call are one sender), so in the 10 ms lockstep a hold rounds up to whole ticks: a
``delay_s`` of 0.025 s arrives 30 ms late, a jitter below 10 ms either holds a frame one tick or
not at all.

Every fault's begin and end is logged with its time in ``FaultInjector.events``
(:class:`FaultEvent`); :meth:`FaultInjector.summary` gives per fault the frames dropped, delayed,
altered (rewritten: value, counter, CRC or DLC) and added, and when the first one was affected.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any


from dbc import load_database
from dbc.database import e2e_signal_names
from dbc.fastcodec import raw_limits

KINDS = ("drop", "freeze_counter", "bad_checksum", "skip_counter", "delay", "jitter", "burst_loss",
         "freeze_value", "stuck_at", "wrong_dlc", "unknown_id_flood")
#: parameters of each kind, beyond message, kind, start_s, end_s
PARAMS: dict[str, tuple[str, ...]] = {
    "drop": (), "freeze_counter": (), "bad_checksum": (), "skip_counter": (),
    "delay": ("delay_s",), "jitter": ("jitter_s", "seed"), "burst_loss": ("burst_frames", "period_s"),
    "freeze_value": ("signal",), "stuck_at": ("signal", "value"), "wrong_dlc": ("dlc",),
    "unknown_id_flood": ("load_pct", "frame_id"),
}
REQUIRED: dict[str, tuple[str, ...]] = {
    "delay": ("delay_s",), "jitter": ("jitter_s",), "burst_loss": ("burst_frames", "period_s"),
    "freeze_value": ("signal",), "stuck_at": ("signal", "value"), "unknown_id_flood": ("load_pct",),
}
COMMON_KEYS = ("message", "kind", "start_s", "end_s")
_WHAT = {"delay_s": "seconds every frame is held, > 0", "jitter_s": "largest extra hold in seconds, > 0",
         "burst_frames": "frames lost per burst, >= 1", "period_s": "seconds from one burst to the next, > 0",
         "signal": "a signal of the message", "value": "the physical value the signal is forced to",
         "load_pct": "flood bus load in percent of 500 kbit/s"}

BUS_BITRATE = 500_000
#: bits of one 8-byte standard data frame on the wire, interframe space and typical stuffing included
FRAME_BITS = 125
FLOOD_FRAMES_PER_S_AT_100 = BUS_BITRATE / FRAME_BITS
#: the node under test: flood frames ride with the frames of the other nodes
DUT_NODE = "TCM"
#: two times this close count as the same instant (ticks are k * 0.01 in floating point)
_EPS = 1e-9


class FaultError(ValueError):
    """A fault entry that cannot be used."""


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


@dataclass(frozen=True)
class Fault:
    """One fault; checked against the DBC when made (``FaultError`` names the bad key)."""
    message: str | None = None
    kind: str = "drop"
    start_s: float = 0.0
    end_s: float = math.inf
    signal: str | None = None
    value: float | str | None = None
    delay_s: float | None = None
    jitter_s: float | None = None
    seed: int = 0
    burst_frames: int | None = None
    period_s: float | None = None
    dlc: int = 4
    frame_id: int = 0x7F0
    load_pct: float | None = None

    def __post_init__(self) -> None:
        _check(self)

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    @property
    def label(self) -> str:
        """The message name; for a flood its id (its ``message`` only says whose frames carry it)."""
        if self.kind == "unknown_id_flood":
            return f"0x{self.frame_id:03X}"
        return str(self.message)

    def params(self) -> dict[str, Any]:
        """The kind's parameters and their values."""
        return {p: getattr(self, p) for p in PARAMS[self.kind]}


_DEFAULTS = {f.name: f.default for f in fields(Fault)}


def _bad(key: str, reason: str) -> FaultError:
    return FaultError(f"{key}: {reason}")


def _set(f: Fault, name: str, value: Any) -> None:
    object.__setattr__(f, name, value)


def _check(f: Fault) -> None:
    """Validate and normalise ``f`` in place; FaultError ``"key: reason"``."""
    db = load_database()
    if f.kind not in KINDS:
        raise _bad("kind", f"{f.kind!r} is not one of {', '.join(KINDS)}")
    for name in ("start_s", "end_s"):
        v = getattr(f, name)
        if not _is_number(v) or math.isnan(v):
            raise _bad(name, f"must be a number of seconds, got {v!r}")
        _set(f, name, float(v))
    if not math.isfinite(f.start_s):
        raise _bad("start_s", f"must be finite, got {f.start_s}")
    if f.end_s <= f.start_s:
        raise _bad("end_s", f"must be after start_s ({f.end_s} <= {f.start_s})")
    own = PARAMS[f.kind]
    for p in _DEFAULTS:
        if p not in COMMON_KEYS and p not in own and getattr(f, p) != _DEFAULTS[p]:
            raise _bad(p, f"is not a parameter of {f.kind} ({_takes(f.kind)})")
    for p in REQUIRED.get(f.kind, ()):
        if getattr(f, p) is None:
            raise _bad(p, f"missing: {f.kind} needs {p} ({_WHAT[p]})")

    names = {m.name for m in db.messages}
    if f.message is None and f.kind != "unknown_id_flood":
        raise _bad("message", f"missing: {f.kind} needs the message it hits")
    if f.message is not None and f.message not in names:
        raise _bad("message", f"unknown message {f.message!r}; the DBC has {', '.join(sorted(names))}")
    msg = db.get_message_by_name(f.message) if f.message is not None else None

    def positive(p: str, integer: bool = False) -> None:
        v = getattr(f, p)
        ok = (isinstance(v, int) and not isinstance(v, bool)) if integer else _is_number(v)
        if not ok or not (v > 0 and math.isfinite(v)):
            raise _bad(p, f"must be a positive {'integer' if integer else 'number'}, got {v!r}")
        if not integer:
            _set(f, p, float(v))

    if f.kind == "delay":
        positive("delay_s")
    elif f.kind == "jitter":
        positive("jitter_s")
        if not isinstance(f.seed, int) or isinstance(f.seed, bool):
            raise _bad("seed", f"must be an integer, got {f.seed!r}")
    elif f.kind == "burst_loss":
        positive("burst_frames", integer=True)
        positive("period_s")
    elif f.kind in ("freeze_value", "stuck_at"):
        sigs = [s.name for s in msg.signals if s.name not in e2e_signal_names(msg)]
        if f.signal not in sigs:
            hint = " (counter and CRC have their own kinds)" if f.signal in {s.name for s in msg.signals} else ""
            raise _bad("signal", f"{f.message} has no signal {f.signal!r}{hint}; it has {', '.join(sigs)}")
        if f.kind == "stuck_at":
            _stuck_raw(f)       # checks the value
    elif f.kind == "wrong_dlc":
        if not isinstance(f.dlc, int) or isinstance(f.dlc, bool) or not 0 <= f.dlc <= 8:
            raise _bad("dlc", f"must be an integer in 0..8, got {f.dlc!r}")
        if f.dlc == msg.length:
            raise _bad("dlc", f"{f.dlc} is the length of {f.message}: that is no fault")
    elif f.kind == "unknown_id_flood":
        fid = f.frame_id
        if isinstance(fid, str):
            try:
                fid = int(fid, 0)
            except ValueError:
                raise _bad("frame_id", f"must be an integer such as 0x7F0, got {f.frame_id!r}") from None
        if not isinstance(fid, int) or isinstance(fid, bool) or not 0 <= fid <= 0x7FF:
            raise _bad("frame_id", f"must be an 11-bit id 0x000..0x7FF, got {f.frame_id!r}")
        known = {m.frame_id: m.name for m in db.messages}
        if fid in known:
            raise _bad("frame_id", f"0x{fid:03X} is {known[fid]} in the DBC; a flood needs an id the DBC "
                                   "does not have")
        _set(f, "frame_id", fid)
        v = f.load_pct
        if not _is_number(v) or not 0 < v <= 100:
            raise _bad("load_pct", f"must be a bus load in percent, in (0, 100], got {v!r}")
        _set(f, "load_pct", float(v))


def _takes(kind: str) -> str:
    p = PARAMS[kind]
    return f"{kind} takes {', '.join(p)}" if p else f"{kind} takes no parameters"


def _signal(f: Fault):
    msg = load_database().get_message_by_name(f.message)
    return msg, msg.get_signal_by_name(f.signal)


def _stuck_raw(f: Fault) -> int:
    """The raw value ``stuck_at`` writes, after checking ``f.value`` against the signal."""
    msg, sig = _signal(f)
    v = f.value
    if isinstance(v, str) and sig.choices:
        by_name = {str(name): int(raw) for raw, name in sig.choices.items()}
        if v not in by_name:
            raise _bad("value", f"{v!r} is not one of the names of {f.message}.{f.signal}: "
                                f"{', '.join(by_name)}")
        return by_name[v]
    if not _is_number(v) or not math.isfinite(v):
        raise _bad("value", f"must be a number in the unit of {f.message}.{f.signal}, got {v!r}")
    lo = -math.inf if sig.minimum is None else sig.minimum
    hi = math.inf if sig.maximum is None else sig.maximum
    raw = int(round((v - sig.offset) / sig.scale))
    raw_lo, raw_hi, _ = raw_limits(sig)
    if not lo <= v <= hi or not raw_lo <= raw <= raw_hi:
        unit = f" {sig.unit}" if sig.unit else ""
        raise _bad("value", f"{v} is outside the range of {f.message}.{f.signal}: [{sig.minimum}, "
                            f"{sig.maximum}]{unit}")
    return raw


def parse_faults(entries, src: str) -> list[Fault]:
    """Faults of a scenario's ``[[faults]]`` tables; FaultError ``"SRC: faults[I]: key: reason"``."""
    faults = []
    known = set(_DEFAULTS)
    for i, e in enumerate(entries or []):
        where = f"{src}: faults[{i}]"
        if not isinstance(e, dict):
            raise FaultError(f"{where} must be a table")
        kind = e.get("kind")
        if kind not in KINDS:
            raise FaultError(f"{where}: kind: {kind!r} is not one of {', '.join(KINDS)}")
        if "start_s" not in e:
            raise FaultError(f"{where}: start_s: missing: every fault needs a start time")
        for key in e:
            if key in COMMON_KEYS or key in PARAMS[kind]:
                continue
            what = "is not a parameter of" if key in known else "is an unknown key for"
            raise FaultError(f"{where}: {key}: {what} {kind} ({_takes(kind)}; and message, start_s, end_s)")
        try:
            faults.append(Fault(**e))
        except FaultError as x:
            raise FaultError(f"{where}: {x}") from None
    return faults


@dataclass
class FaultEvent:
    t_s: float
    message: str
    kind: str
    what: str          # "begin" or "end"
    signal: str | None = None


class FaultLog(list):
    """``FaultInjector.events``: the begin/end events, with the injector's :meth:`summary`."""

    def __init__(self, stages: "list | None" = None, frozen_summary: list | None = None):
        super().__init__()
        # the injector's stages, not the injector: the injector holds this log, and a reference
        # back would make the pair a cycle that only the cyclic collector frees
        self._stages = stages
        self._frozen = frozen_summary

    def summary(self) -> list[dict[str, Any]]:
        if self._stages is not None:
            return _summary(self._stages)
        return list(self._frozen or [])

    def __reduce__(self):           # pickles as the events and a snapshot of the summary
        return (_restore_log, (list(self), self.summary()))


def _restore_log(events: list, summary: list) -> FaultLog:
    log = FaultLog(None, summary)
    log.extend(events)
    return log


# ---- the stages: one per fault, applied in order --------------------------------------------


def _summary(stages: list) -> list[dict[str, Any]]:
    """Per fault, in order: what it is and what it did to the frames."""
    out = []
    for st in stages:
        f = st.fault
        out.append({
            "message": f.label, "signal": f.signal, "kind": f.kind, "params": f.params(),
            "start_s": f.start_s, "end_s": None if math.isinf(f.end_s) else f.end_s,
            "frames_affected": st.dropped + st.delayed + st.altered + st.added,
            "frames_dropped": st.dropped, "frames_delayed": st.delayed,
            "frames_altered": st.altered, "frames_added": st.added,
            "first_affected_s": None if st.first_s is None else round(st.first_s, 6),
        })
    return out
