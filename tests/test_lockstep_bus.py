"""The lockstep bus: python-can's virtual bus semantics without the copies, and the closed loop on
it identical to the closed loop on python-can's own virtual bus."""
from __future__ import annotations

import can
import numpy as np
import pytest

from hil.rig.lockstep_bus import LockstepBus
from hil.rig.runner import run_lockstep
from hil.rig.scenario import parse_scenario


def _msg(i, t=0.0):
    return can.Message(arbitration_id=0x100 + i, data=bytes([i] * 8), is_extended_id=False, timestamp=t)


@pytest.mark.parametrize("interface", ["lockstep", "virtual"])
def test_same_semantics_as_the_virtual_bus(interface):
    kw = dict(interface=interface, channel=f"sem-{interface}", receive_own_messages=False, preserve_timestamps=True)
    a, b, c = can.Bus(**kw), can.Bus(**kw), can.Bus(**kw)     # through python-can's interface registry
    try:
        for i in range(5):
            a.send(_msg(i, t=0.01 * i))
        b.send(_msg(9, t=1.0))
        assert a.recv(0.0).arbitration_id == 0x109 and a.recv(0.0) is None       # never its own
        got = [b.recv(0.0) for _ in range(6)]
        assert [m.arbitration_id for m in got[:5]] == [0x100 + i for i in range(5)] and got[5] is None
        assert [m.timestamp for m in got[:5]] == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04])
        assert [c.recv(0.0).arbitration_id for _ in range(6)] == [0x100, 0x101, 0x102, 0x103, 0x104, 0x109]
        c.set_filters([{"can_id": 0x102, "can_mask": 0x7FF}])
        for i in range(4):
            a.send(_msg(i))
        assert c.recv(0.05).arbitration_id == 0x102       # filtered by BusABC.recv as on any bus
    finally:
        for bus in (a, b, c):
            bus.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(_msg(1))


def test_drain_and_channels_are_separate():
    a, b, other = LockstepBus("d1"), LockstepBus("d1"), LockstepBus("d2")
    try:
        for i in range(3):
            a.send(_msg(i))
        assert [m.arbitration_id for m in b.drain()] == [0x100, 0x101, 0x102] and b.drain() == []
        assert other.drain() == []
        b.set_filters([{"can_id": 0x101, "can_mask": 0x7FF}])
        for i in range(3):
            a.send(_msg(i))
        assert [m.arbitration_id for m in b.drain()] == [0x101]
    finally:
        for bus in (a, b, other):
            bus.shutdown()


def test_copy_frames_isolates_receivers():
    a, b = LockstepBus("cp", copy_frames=True), LockstepBus("cp", copy_frames=True)
    m = _msg(1)
    a.send(m)
    got = b.recv(0.0)
    assert got is not m and got.data == m.data
    a.shutdown(), b.shutdown()


SHORT = """
name = "bus_check"
duration_s = 9.0
app_pct = [[0.0, 0.0], [0.5, 80.0]]
lever = [[0.0, "D"]]

[[faults]]
message = "HIL_ShaftSpeeds"
kind = "drop"
start_s = 6.0
end_s = 6.05
"""


def test_closed_loop_identical_on_lockstep_and_virtual_buses():
    sc = parse_scenario(SHORT)
    fast, ref = run_lockstep(sc, bus="lockstep"), run_lockstep(sc, bus="virtual")
    assert len(fast.log) == len(ref.log) > 7000
    assert all(a.arbitration_id == b.arbitration_id and a.data == b.data and a.timestamp == b.timestamp
               for a, b in zip(fast.log, ref.log))
    for col in fast.trace:
        assert np.array_equal(fast.trace[col], ref.trace[col]), col
    assert (fast.frames_sent, fast.frames_received, fast.frame_errors) == (ref.frames_sent, ref.frames_received, ref.frame_errors)
    with pytest.raises(ValueError, match="lockstep"):
        run_lockstep(sc, bus="socketcan")
