"""Our TCM as a CAN node: CAN in -> inputs -> controller -> outputs -> CAN out.

``step(now_s, frames) -> frames``; runs its control every 10 ms (the cycle of its messages in the
DBC) and sends TCM_ClutchCmd, TCM_TorqueRequest and TCM_Status. It knows the plant only through
the frames.
"""
from __future__ import annotations

from typing import Iterable, Sequence

import can

from dbc import Encoder, Receiver, load_database

from .calibration import Calibration
from .controller import TcmController, TcmOutputs
from .inputs import RX_MESSAGES, TcmInputs, read_inputs

TX_MESSAGES = ("TCM_ClutchCmd", "TCM_TorqueRequest", "TCM_Status")


def clutch_cmd_signals(o: TcmOutputs) -> dict[str, float]:
    return {"ClutchForceC1Setpoint": o.force_c1_n, "ClutchForceC2Setpoint": o.force_c2_n,
            "SyncTargetP1": o.sync_p1, "SyncTargetP2": o.sync_p2,
            "SyncForceP1": o.sync_force_p1_n, "SyncForceP2": o.sync_force_p2_n}


def torque_request_signals(o: TcmOutputs) -> dict[str, float]:
    return {"TorqueRequestMode": int(o.torque_request_mode), "TorqueRequestValue": o.torque_request_nm}


def status_signals(o: TcmOutputs) -> dict[str, float]:
    sig = {"CurrentGear": int(o.current_gear), "TargetGear": int(o.target_gear),
           "ShiftActive": int(o.shift_active), "ShiftPhase": int(o.shift_phase),
           "PreselectedGearP1": o.sync_p1, "PreselectedGearP2": o.sync_p2,
           "DriveMode": int(o.drive_mode), "ShiftType": int(o.shift_type)}
    sig.update({k: int(v) for k, v in o.faults.items()})
    sig.update(RequestRefused=int(o.refused != 0), RefuseReason=int(o.refused),
               ClutchTempEstC1=o.clutch_temp_est_c[0], ClutchTempEstC2=o.clutch_temp_est_c[1])
    return sig


BUILDERS = {"TCM_ClutchCmd": clutch_cmd_signals, "TCM_TorqueRequest": torque_request_signals,
            "TCM_Status": status_signals}


class TcmNode:
    def __init__(self, cal: Calibration | None = None):
        db = load_database()
        self.controller = TcmController(cal)
        self.encoder = Encoder(db)
        self.receiver = Receiver(db, messages=RX_MESSAGES)
        self.period_ms = int(round(self.encoder.cycle_time_s("TCM_ClutchCmd") * 1000))
        self._next_ms = 0
        self.inputs: TcmInputs | None = None
        self.outputs: TcmOutputs | None = None
        self.frames_received = 0

    def step(self, now_s: float, frames: Iterable[can.Message] = (),
             rx_times_s: Sequence[float] | None = None) -> list[can.Message]:
        """Feed ``frames``, then run the control when it is due. ``rx_times_s``: each frame's
        arrival on this node's clock (the real-time rig, :func:`hil.rig.rt_clock.arrival_times`);
        without it a frame counts as arrived at ``now_s`` (lockstep)."""
        if rx_times_s is None:
            for f in frames:
                self.frames_received += 1
                self.receiver.feed(f, now_s)
        else:
            for f, t in zip(frames, rx_times_s, strict=True):
                self.frames_received += 1
                self.receiver.feed(f, t)
        now_ms = int(round(now_s * 1000))
        if now_ms < self._next_ms:
            return []
        self._next_ms = now_ms + self.period_ms
        self.inputs = read_inputs(self.receiver, now_s, self.inputs)
        self.outputs = self.controller.update(self.inputs)
        return [self.encoder.encode(name, build(self.outputs), now_s) for name, build in BUILDERS.items()]
