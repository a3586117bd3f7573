"""Raw <-> physical value conversion shared by :mod:`dbc.encoder` and :mod:`dbc.receiver`.

``_phys`` applies a signal's scale and offset; ``_as_float`` turns what a caller hands the
encoder (a number, a choice name of the signal's value table, a cantools ``NamedSignalValue``)
into a float, or raises for what is not a number.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from cantools.database.can import Signal

#: "signal not given" (also the default the generated encoders pass to ``get``)
_MISSING = object()
_INF = math.inf
_FLOAT_MAX = sys.float_info.max


def _phys(sig: Signal, raw: float) -> float:
    return raw * sig.scale + sig.offset


def _as_float(value: Any, field: Any) -> float:
    """``value`` as a float for the encoder's ``field`` (its ``name`` and value-table ``choices``)."""
    if isinstance(value, str):
        try:
            return float(field.choices[value])
        except KeyError:
            raise ValueError(
                f"{field.name}: {value!r} is not one of its choices {sorted(field.choices)}"
            ) from None
    inner = getattr(value, "value", _MISSING)  # cantools NamedSignalValue
    if inner is not _MISSING and not isinstance(value, (int, float)):
        value = inner
    try:
        return float(value)
    except OverflowError:  # a finite int beyond float range: saturates
        return _FLOAT_MAX if value > 0 else -_FLOAT_MAX
    except (TypeError, ValueError):
        raise TypeError(
            f"{field.name}: value {value!r} of type {type(value).__name__} is not a number"
        ) from None
