"""CAN logs: read and write every format python-can knows (:mod:`.io`, the API of :mod:`.frames`,
:mod:`.read` with its parsers :mod:`.candump` and :mod:`.pycan_readers`, :mod:`.write`,
:mod:`.formats`, :mod:`.busload`), record a bus (:mod:`.record`), play a log onto a bus with its
timing (:mod:`.replay`), decode with a DBC (:mod:`.decode`: :mod:`.decoder`, :mod:`.signal_table`,
:mod:`.decode_report`), export to MDF 4 (:mod:`.mdf`), plot (:mod:`.plot`).

It may import :mod:`hil.rig` (buses, stop signals) and ``dbc``; never the test framework, tools or
command line. ``from hil.logs import read_frames, write_frames, Frames, LogError`` is the public
reading and writing API.
"""
from hil.logs.io import *  # noqa: F401,F403  (the public API of hil.logs.io)
from hil.logs.io import __all__  # noqa: F401
