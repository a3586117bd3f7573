"""Misbehaving TCMs for the virtual-time tests, as processes on the bus (``python tests/vt_tcms.py
MODE``; the bus from CAN_INTERFACE / CAN_CHANNEL, as the rig hands it to a TCM command):

- ``bad_crc_ack``: answers every HIL_SimClock with a TCM_SimAck whose CRC is wrong, sends nothing else;
- ``skip:N``: answers every clock with a good ack except tick N's (a cycle lost once), sends nothing else.
"""
from __future__ import annotations

import os
import sys

import can

from dbc import Encoder, load_database
from hil.rig.buses import NodeBus, bus_settings
from hil.rig.virtual_time import CLOCK_ID, clock_mode, tick_of


def main(mode: str) -> int:
    cfg = bus_settings(os.environ["CAN_INTERFACE"], os.environ["CAN_CHANNEL"])
    bus = NodeBus(cfg, "tcm")
    enc = Encoder(load_database())
    last = -1
    try:
        while True:
            m = bus.recv(5.0)
            if m is None:
                return 0            # the rig has gone
            if m.arbitration_id != CLOCK_ID or clock_mode(m) != 1:
                continue
            n = tick_of(m)
            if n is None or n <= last:
                continue
            last = n
            if mode == f"skip:{n}":
                continue
            ack = enc.encode("TCM_SimAck", {"SimTickAck": n}, 0.0)
            if mode == "bad_crc_ack":
                data = bytearray(ack.data)
                data[0] ^= 0xFF
                ack = can.Message(arbitration_id=ack.arbitration_id, is_extended_id=False, data=bytes(data))
            bus.send(ack)
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
