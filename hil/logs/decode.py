"""``dct-hil decode``: a CAN log turned into signal columns with the DBC, vectorized.

    dct-hil decode runs/case1/can.log --signals EngineSpeed,VehicleSpeed -o case1.csv

Any log python-can reads (.log candump -L, .asc, .blf, ...; bad lines are skipped and named).
Frames are grouped by identifier into ``(n, 8)`` byte arrays and every signal is cut out of all
frames of its message at once with 64-bit integer arithmetic (Intel and Motorola, signed, IEEE
float), then scaled.  A frame is used only if its id is in the DBC, its length is the message's
length and its CRC in byte 0 is right (CRC-8 SAE J1850, as dbc.frame_crc); the others are
counted per kind (wrong DLCs per message, with the DLC seen).  A log none of whose frames
matches the DBC says so, with the ids seen and the frames of each.  A file that is no log at all
(missing, a directory, an unknown suffix, binary data under a text suffix, garbage) or has no
frame is a one-line error and exit status 2; a damaged log keeps its good frames and names the
damage.

Layout of the table (:func:`decode_log`, the CSV): a ``t_s`` column -- seconds since the
first frame of the log -- then one column per signal, named as in the DBC.  By default
there is one row per used frame of every message that carries one of the chosen signals,
in file order; each row holds the last value of every signal so far (NaN, an empty CSV
cell, before its message was first seen).  With ``--period P`` there is instead one row
every P seconds from t_s = 0, holding the last value at or before that time.
"""
from __future__ import annotations

from hil.logs.decode_report import report_lines
from hil.logs.decoder import REJECT_KINDS, DecodedMessage, DecodeResult, decode_frames, load_dbc
from hil.logs.signal_table import SignalTable, decode_log, resolve_signals, signal_table, write_csv

# the library behind it: the decoder (:mod:`.decoder`), the signal table and its CSV
# (:mod:`.signal_table`), the report of what was skipped (:mod:`.decode_report`)
__all__ = [
    "REJECT_KINDS", "DecodedMessage", "DecodeResult", "SignalTable", "decode_frames",
    "decode_log", "resolve_signals", "signal_table", "load_dbc", "report_lines", "write_csv",
]

HELP = "decode a CAN log (.log .asc .blf ...) into signal columns (CSV) with the DBC"
DESCRIPTION = __doc__.split("\n", 1)[1].strip()
