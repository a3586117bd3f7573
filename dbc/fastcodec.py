"""Generated frame encoders and decoders for Intel integer messages.

:class:`dbc.Encoder` and :class:`dbc.Receiver` spend most of their time turning
physical values into a payload and back.  For every message whose signals are
all little-endian (Intel) integers -- every message of the shipped contract --
this module generates, once per message, two straight-line Python functions
from the signal table (start bit, length, sign, scale, offset, limits):

* ``encode_<Message>(get, enc, tx, timestamp_s) -> can.Message``: the frame
  from the physical values ``get(name, MISSING)`` returns.  Out-of-range, NaN
  and inf values are saturated / replaced exactly as :class:`dbc.Encoder`
  documents (noted through ``enc._note``, counted in ``enc.saturations``); the
  alive counter comes from ``tx.counter`` (and is advanced), the CRC is
  computed last.
* ``decode_<Message>(data) -> dict | None``: every signal's value, CRC and
  counter included, exactly as cantools' ``Message.decode(data,
  decode_choices=False, scaling=True)`` returns it (the same int or float, to
  the bit), or None if a raw value lies outside the signal's ``[minimum,
  maximum]``.  ``data`` must have the message's length.

The generated code has one block per signal and no loop; every constant is
inlined with ``repr`` (exact for int and float).  The encoder builds the
payload as one int, the decoder reads each signal from the bytes it spans
(small ints are cheaper in CPython than shifting a 64-bit one).
``encoder_source`` / ``decoder_source`` return the text for reading;
``tests/test_codec_fast.py`` checks both against cantools on every message.

>>> from dbc import load_database
>>> print(decoder_source(load_database().get_message_by_name("GSM_Lever")))
def decode_GSM_Lever(d):
    r0 = d[0]
    r1 = d[1] & 15
    r2 = d[1] >> 4
    r3 = d[2] & 1
    r4 = d[2] >> 1 & 1
    return {'Gsm_CRC': r0, 'Gsm_Counter': r1, 'LeverPosition': r2, 'TipUp': r3, 'TipDown': r4}
<BLANKLINE>
"""

from __future__ import annotations

import linecache
import math
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from types import CodeType
from typing import Any

import can
from cantools.database.can import Message, Signal
from cantools.database.conversion import BaseConversion, IdentityConversion

from .crc import CRC8_TABLE, CRC8_XOR_OUT

__all__ = [
    "PackField",
    "is_intel_integer",
    "encoder_source",
    "build_encoder",
    "decoder_source",
    "build_decoder",
    "raw_limits",
]

_INF = math.inf


def is_intel_integer(msg: Message) -> bool:
    """Whether the generated codec handles ``msg`` (else cantools does)."""
    return not msg.is_multiplexed() and all(
        s.byte_order == "little_endian" and not s.is_float and s.scale != 0 for s in msg.signals
    )


def _bit_range(sig: Signal) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def raw_limits(sig: Signal) -> tuple[int, int, bool]:
    """``(raw_lo, raw_hi, wider)`` for an integer signal.

    ``[raw_lo, raw_hi]`` are the raw values whose physical value lies inside
    ``[minimum, maximum]`` (and inside the bit field); ``wider`` tells whether
    the bit field can carry raw values outside that interval.
    """
    bit_lo, bit_hi = _bit_range(sig)
    lo, hi = bit_lo, bit_hi
    scale, offset = sig.scale, sig.offset
    if scale:
        bounds = []
        for phys in (sig.minimum, sig.maximum):
            bounds.append(None if phys is None else (phys - offset) / scale)
        if scale < 0:
            bounds.reverse()
        if bounds[0] is not None:
            lo = max(lo, math.ceil(bounds[0] - 1e-9))
        if bounds[1] is not None:
            hi = min(hi, math.floor(bounds[1] + 1e-9))
    if lo > hi:  # inconsistent DBC: fall back to the bit field
        lo, hi = bit_lo, bit_hi
    return lo, hi, (lo > bit_lo or hi < bit_hi)


@lru_cache(maxsize=None)
def _code(name: str, source: str) -> CodeType:
    """Compiled once per distinct source (every Encoder / Receiver builds its own functions)."""
    filename = f"<dbc.fastcodec {name} {zlib.crc32(source.encode()):08x}>"
    # register the text so that tracebacks and profilers can show it
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    return compile(source, filename, "exec")


def _compile(name: str, source: str, namespace: dict[str, Any]) -> Callable:
    exec(_code(name, source), namespace)  # noqa: S102 - our own template
    # taken out of its own globals: a function in the namespace it closes over is a reference
    # cycle (with every field object the namespace holds) that only the cyclic collector frees
    fn = namespace.pop(name)
    fn.source = source
    return fn


def _ident(msg: Message) -> str:
    return "".join(c if c.isalnum() else "_" for c in msg.name)


# --------------------------------------------------------------------------
# encoder
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class PackField:
    """What the generated encoder needs of one payload signal.

    ``minimum``/``maximum`` are the physical limits the encoder saturates to,
    ``raw_lo``/``raw_hi`` the raw values they map to, ``initial_raw`` the raw
    value of a signal that is not given (or NaN / inf); ``field`` is handed to
    ``as_float`` for values that are neither int nor float.
    """

    name: str
    shift: int
    length: int
    minimum: float
    maximum: float
    offset: float
    scale: float
    raw_lo: int
    raw_hi: int
    initial_raw: int
    field: Any = None

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def raw(self, x: float) -> int:
        """Raw value of an in-range physical value (cantools' rounding: half to even)."""
        return round((x - self.offset) / self.scale)

    def bits(self, raw: int) -> int:
        return (raw & self.mask) << self.shift

    def needs_clamp(self) -> bool:
        """Whether rounding a value inside [minimum, maximum] could leave
        [raw_lo, raw_hi].  ``round((x - offset) / scale)`` is monotonic in x,
        so checking both ends proves it for every value in between."""
        ends = sorted((self.raw(self.minimum), self.raw(self.maximum)))
        return ends[0] < self.raw_lo or ends[1] > self.raw_hi

    def saturated_bits(self, x: float) -> int:
        """Bits for a value outside [minimum, maximum], NaN or +-inf."""
        if x != x or x == _INF or x == -_INF:
            return self.bits(self.initial_raw)
        return self.bits(self.clamp(self.raw(self.minimum if x < self.minimum else self.maximum)))

    def clamp(self, raw: int) -> int:
        return self.raw_lo if raw < self.raw_lo else self.raw_hi if raw > self.raw_hi else raw


def _crc_expr(seed: int, d: str = "d") -> str:
    """CRC-8 over bytes 1..7 of ``d`` after the data-ID register ``seed``, final XOR included."""
    expr = f"{seed} ^ {d}[1]"
    for i in range(2, 8):
        expr = f"T[{expr}] ^ {d}[{i}]"
    return f"T[{expr}] ^ {CRC8_XOR_OUT}"


def _power_of_two(x: float) -> bool:
    """x = 2**k exactly (then v / x and v * (1 / x) are the same double for every v in range)."""
    return x > 0 and math.frexp(x)[0] == 0.5


def _shifted(expr: str, shift: int) -> str:
    return expr if shift == 0 else f"{expr} << {shift}"


def encoder_source(
    msg: Message, fields: Sequence[PackField], crc_seed: int | None, has_counter: bool
) -> str:
    """Source of the frame encoder of ``msg`` for the payload signals ``fields``
    (``crc_seed``: CRC register after the data ID, None for no CRC in byte 0;
    ``has_counter``: alive counter in bits 8..11)."""
    fn = f"encode_{_ident(msg)}"
    lines = [f"def {fn}(get, enc, tx, timestamp_s):", "    p = 0", "    n = 0"]
    for i, f in enumerate(fields):
        raw = "v"
        if f.offset != 0:
            raw = f"(v - ({f.offset!r}))"
        if f.scale != 1:
            # dividing by a power of two is multiplying by its inverse, bit for bit
            raw = f"{raw} * ({1.0 / f.scale!r})" if _power_of_two(f.scale) else f"{raw} / ({f.scale!r})"
        raw = f"round({raw})"
        if f.needs_clamp():
            raw = f"F[{i}].clamp({raw})"
        if f.raw_lo < 0 or f.needs_clamp():  # two's complement (or a clamp) needs the mask
            raw = f"({raw} & {f.mask})"
        in_range = f"({f.minimum!r}) <= v <= ({f.maximum!r})"
        saturate = [
            "            n += 1",
            f"            enc._note(MSG, {f.name!r})",
            f"            p |= F[{i}].saturated_bits(v)",
        ]
        lines += [f"    v = get({f.name!r}, MISSING)", "    if v is not MISSING:"]
        if f.scale == 1 and f.offset == int(f.offset) and not f.needs_clamp():
            # an int needs no float round trip: v - offset is the raw value itself
            # (the same number as round(v - offset) below 2**53, and beyond that
            # the value is out of range anyway)
            raw_int = "v" if f.offset == 0 else f"(v - ({int(f.offset)}))"
            if f.raw_lo < 0:
                raw_int = f"({raw_int} & {f.mask})"
            lines += [
                "        if v.__class__ is int:",
                f"            if {in_range}:",
                f"                p |= {_shifted(raw_int, f.shift)}",
                "            else:  # out of range",
                *("    " + line for line in saturate),
                "        else:",
                "            if v.__class__ is not float:",
                f"                v = as_float(v, F[{i}].field)",
                f"            if {in_range}:",
                f"                p |= {_shifted(raw, f.shift)}",
                "            else:  # out of range, NaN or +-inf",
                *("    " + line for line in saturate),
            ]
        else:
            lines += [
                "        if v.__class__ is not float and v.__class__ is not int:",
                f"            v = as_float(v, F[{i}].field)",
                f"        if {in_range}:",
                f"            p |= {_shifted(raw, f.shift)}",
                "        else:  # out of range, NaN or +-inf",
                *saturate,
            ]
        initial = f.bits(f.initial_raw)
        if initial:
            lines += ["    else:", f"        p |= {initial}  # initial value"]
    if has_counter:
        used = 0
        for f in fields:
            used |= f.mask << f.shift
        lines += ["    counter = tx.counter", "    tx.counter = (counter + 1) & 15"]
        if used & 0xF00:  # a signal overlaps the counter bits: the counter wins
            lines.append(f"    p &= {~0xF00 & ((1 << (8 * msg.length)) - 1)}")
        lines.append("    p |= counter << 8")
    lines.append(f"    d = bytearray(p.to_bytes({msg.length}, 'little'))")
    if crc_seed is not None:
        lines.append(f"    d[0] = {_crc_expr(crc_seed)}")
    lines += [
        "    if n:",
        "        enc.saturations[MSG] += n",
        "    # positional: (timestamp, arbitration_id, is_extended_id, is_remote_frame,",
        "    # is_error_frame, channel, dlc, data) -- keywords cost more than the rest",
        f"    return Message(timestamp_s, {msg.frame_id}, False, False, False, None, "
        f"{msg.length}, d)",
    ]
    return "\n".join(lines) + "\n"


def build_encoder(
    msg: Message,
    fields: Sequence[PackField],
    crc_seed: int | None,
    has_counter: bool,
    missing: object,
    as_float: Callable,
) -> Callable:
    """Compiled :func:`encoder_source`; ``missing`` is the sentinel ``get``
    returns for a signal not given, ``as_float(value, field)`` converts
    values that are neither int nor float."""
    namespace = {
        "MISSING": missing, "as_float": as_float, "F": tuple(fields), "MSG": msg.name,
        "T": CRC8_TABLE, "Message": can.Message,
    }
    return _compile(f"encode_{_ident(msg)}",
                    encoder_source(msg, fields, crc_seed, has_counter), namespace)


# --------------------------------------------------------------------------
# decoder
# --------------------------------------------------------------------------


def _decode_conversion(sig: Signal) -> BaseConversion:
    """The conversion cantools applies for ``decode_choices=False``."""
    conv = sig.conversion
    return BaseConversion.factory(
        scale=conv.scale, offset=conv.offset, choices=None, is_float=conv.is_float
    )


def _field_expr(start: int, length: int) -> str:
    """Unsigned raw value of the Intel bit field ``start``/``length`` from the bytes ``d``."""
    first, last, k = start // 8, (start + length - 1) // 8, start % 8
    parts = [f"d[{first}]"] + [f"d[{i}] << {8 * (i - first)}" for i in range(first + 1, last + 1)]
    expr = " | ".join(parts)
    if k:
        expr = f"({expr}) >> {k}" if len(parts) > 1 else f"{expr} >> {k}"
    if k + length < 8 * len(parts):
        expr = f"{expr} & {(1 << length) - 1}"
    return expr


def decoder_source(msg: Message) -> str:
    """Source of the decoder of ``msg`` (all its signals)."""
    fn = f"decode_{_ident(msg)}"
    lines = [f"def {fn}(d):"]
    values = []
    for i, sig in enumerate(msg.signals):
        r = f"r{i}"
        lines.append(f"    {r} = {_field_expr(sig.start, sig.length)}")
        if sig.is_signed:
            lines.append(f"    if {r} > {(1 << (sig.length - 1)) - 1}:")
            lines.append(f"        {r} -= {1 << sig.length}")
        raw_lo, raw_hi, wider = raw_limits(sig)
        if wider:
            bit_lo, _ = _bit_range(sig)
            if raw_lo == bit_lo:
                lines.append(f"    if {r} > {raw_hi}:")
            else:
                lines.append(f"    if not {raw_lo} <= {r} <= {raw_hi}:")
            lines.append("        return None")
        conv = _decode_conversion(sig)
        if isinstance(conv, IdentityConversion):
            values.append(f"{sig.name!r}: {r}")  # cantools returns the raw value itself
        elif conv.offset == 0 and conv.scale > 0:   # + 0 changes nothing: raw * scale is never -0.0
            values.append(f"{sig.name!r}: {r} * ({conv.scale!r})")
        else:  # LinearConversion / LinearIntegerConversion.raw_to_scaled, verbatim
            values.append(f"{sig.name!r}: {r} * ({conv.scale!r}) + ({conv.offset!r})")
    lines.append("    return {" + ", ".join(values) + "}")
    return "\n".join(lines) + "\n"


def build_decoder(msg: Message) -> Callable[[bytes], dict[str, Any] | None]:
    """Compiled :func:`decoder_source`."""
    return _compile(f"decode_{_ident(msg)}", decoder_source(msg), {})
