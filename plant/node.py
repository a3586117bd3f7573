"""The plant as a CAN node: the powertrain plus the rest of the bus it plays.

It sends what the ECM, the ABS, the gear lever (GSM) and the HIL I/O (the TCM's wired speed
sensors and actuator feedback) would send, at their DBC cycle times, from the powertrain state and
the driver's inputs; it reads the TCM's actuator commands, torque request and status. It knows
the TCM only through these frames.

``step(now_s, frames) -> frames``: apply what was received, integrate the physics from the last
call to ``now_s``, then send the frames that are due at ``now_s``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import can

from dbc import Encoder, MessageStatus, Receiver, load_database
from dbc.enums import SYNCHRONIZING, Lever, TorqueRequestMode

from .params import NEUTRAL, P1_GEARS, P2_GEARS, ParamSet
from .physics import RPM_PER_RAD_S, Inputs, Powertrain

MS_TO_KMH = 3.6


@dataclass
class DriverInputs:
    """What the driver and the road do at one instant (SI; pedal positions as fractions 0..1)."""

    app: float = 0.0
    brake: float = 0.0
    lever: Lever = Lever.P
    tip_up: bool = False
    tip_down: bool = False
    grade_rad: float = 0.0
    steering_rad: float = 0.0
    ambient_c: float = 20.0


def _stand_still(_t: float) -> DriverInputs:
    return DriverInputs(lever=Lever.D)


@dataclass
class PlantEvent:
    t_s: float
    kind: str
    detail: str = ""


@dataclass
class CommandLoss:
    """One loss of the TCM's commands (TCM_ClutchCmd): when the plant noticed it, the last good
    frame before, and the receiver's counts of the message then and at the resumption (None
    while lost), from which the rejected frames of the outage by kind follow."""

    t_s: float
    last_good_s: float | None
    counts_before: MessageStatus
    t_resumed_s: float | None = None
    counts_after: MessageStatus | None = None


@dataclass
class _Schedule:
    cycle_ms: int
    next_ms: int = 0


#: the TCM's actuator commands count as lost once this many of its cycles passed without a good
#: frame: the third frame in a row missing (the receiver's own timeout, "more than 3 cycles", would
#: notice it a cycle later, at the fourth: a frame is stamped when the plant steps, a tick after it
#: was sent). Only TCM_ClutchCmd: the plant's other inputs keep the receiver's timeout
COMMANDS_LOST_CYCLES = 3

TX_MESSAGES = ("ECM_EngineData", "ECM_EngineTemp", "ABS_VehicleData", "GSM_Lever",
               "HIL_ShaftSpeeds", "HIL_ActuatorFeedback")
RX_MESSAGES = ("TCM_ClutchCmd", "TCM_TorqueRequest", "TCM_Status")


class PlantNode:
    """Powertrain + ECM + ABS + GSM + HIL I/O on the bus."""

    def __init__(self, params: ParamSet | None = None,
                 driver: Callable[[float], DriverInputs] | None = None, *,
                 v0_m_s: float = 0.0, ambient_c: float = 20.0, profile: str = "dct"):
        """``profile``: ``"dct"`` (our contract, the default) or ``"ford"`` (the Ford CGEA 1.2 PT-CAN
        frames of the optional opendbc package plus our HIL I/O frames; see :mod:`plant.ford`)."""
        self.powertrain = Powertrain(params, ambient_c=ambient_c, v0_m_s=v0_m_s)
        self.driver = driver or _stand_still
        db = load_database()
        self.encoder = Encoder(db)
        self.receiver = Receiver(db, messages=RX_MESSAGES)
        self.profile = profile
        self.ford = None                 # plant.ford.FordProfile in the "ford" profile
        tx = TX_MESSAGES
        if profile == "ford":
            from .ford import DCT_MESSAGES_KEPT, FordProfile    # needs the optional opendbc package
            self.ford = FordProfile()
            tx = DCT_MESSAGES_KEPT
        elif profile != "dct":
            raise ValueError(f"unknown bus profile {profile!r} (dct or ford)")
        self.schedule = {m: _Schedule(int(round(self.encoder.cycle_time_s(m) * 1000))) for m in tx}
        self.inputs = Inputs(sync_p1=self.powertrain.sync_engaged(1), sync_p2=self.powertrain.sync_engaged(2),
                             ambient_c=ambient_c)
        self.t_last_s: float | None = None
        self.events: list[PlantEvent] = []
        self.invalid_commands = 0
        #: the first invalid synchronizer target: (time, shaft, value) (the DBC rejects it)
        self.first_invalid_command: tuple[float, int, int] | None = None
        #: every loss of the TCM's commands after they were first heard
        self.command_losses: list[CommandLoss] = []
        self._good_counts: MessageStatus | None = None       # TCM_ClutchCmd's counts at its last good frame
        self._last_good_s: float | None = None
        cycle = self.receiver.cycle_time_s("TCM_ClutchCmd")
        self._commands_lost_s = COMMANDS_LOST_CYCLES * cycle - 1e-9
        self.commands_lost = True        # no TCM heard yet: actuators unpowered
        self.driver_now = self.driver(0.0)
        self.frames_sent = 0
        self.frames_received = 0
        self._accel_m_s2 = 0.0

    # ----------------------------------------------------------------------------------------
    def step(self, now_s: float, frames: Iterable[can.Message] = (),
             rx_times_s: Sequence[float] | None = None) -> list[can.Message]:
        """Feed ``frames``, advance the physics to ``now_s``, return the frames due. ``rx_times_s``:
        each frame's arrival on this node's clock (the real-time rig); without it, ``now_s``."""
        for i, f in enumerate(frames):
            self.frames_received += 1
            t = now_s if rx_times_s is None else rx_times_s[i]
            if self.ford is None or not self.ford.feed(f, t):
                self.receiver.feed(f, t)
        t_last = self.t_last_s
        if t_last is None or now_s > t_last:
            self._apply_commands(now_s)
            if t_last is not None:
                self._apply_driver(self.driver_now)      # the driver as he was at t_last (ZOH)
                v_before = self.powertrain.v_vehicle_m_s
                self.powertrain.advance(now_s - t_last)
                self._accel_m_s2 = (self.powertrain.v_vehicle_m_s - v_before) / (now_s - t_last)
                self.driver_now = self.driver(now_s)
            self.t_last_s = now_s
        return self._due_frames(now_s)

    # ---- what the TCM asks for --------------------------------------------------------------
    def _clutch_command(self, now_s: float) -> dict[str, float] | None:
        """TCM_ClutchCmd's values, None once COMMANDS_LOST_CYCLES cycles passed without a good frame
        (or the receiver has none: timed out, E2E-invalid, never heard)."""
        cmd = self.receiver.value("TCM_ClutchCmd", now_s)
        if cmd is not None and now_s - self.receiver.last_rx("TCM_ClutchCmd") >= self._commands_lost_s:
            return None
        return cmd

    def _reject_sync_target(self, now_s: float, shaft: int, value: int) -> None:
        self.invalid_commands += 1
        if self.first_invalid_command is None:
            self.first_invalid_command = (now_s, shaft, value)

    def _apply_commands(self, now_s: float) -> None:
        cmd = self._clutch_command(now_s)
        i = self.inputs
        if cmd is None:
            if not self.commands_lost:
                self.events.append(PlantEvent(now_s, "tcm_commands_lost",
                                              "actuators unpowered: both clutches open, synchronizers hold"))
                self.command_losses.append(CommandLoss(now_s, self._last_good_s, self._good_counts))
            self.commands_lost = True
            i.force_c1_set_n = 0.0
            i.force_c2_set_n = 0.0
        else:
            if self.commands_lost and self.t_last_s is not None:
                self.events.append(PlantEvent(now_s, "tcm_commands_resumed"))
            last = self.receiver.last_rx("TCM_ClutchCmd")
            if last != self._last_good_s:           # a new good frame: the counts the next loss starts from
                self._last_good_s = last
                self._good_counts = self.receiver.status("TCM_ClutchCmd", now_s)
            if self.commands_lost and self.command_losses and self.command_losses[-1].t_resumed_s is None:
                loss = self.command_losses[-1]
                loss.t_resumed_s, loss.counts_after = now_s, self._good_counts
            self.commands_lost = False
            i.force_c1_set_n = float(cmd["ClutchForceC1Setpoint"])
            i.force_c2_set_n = float(cmd["ClutchForceC2Setpoint"])
            i.sync_force_p1_n = float(cmd["SyncForceP1"])
            i.sync_force_p2_n = float(cmd["SyncForceP2"])
            g1, g2 = int(cmd["SyncTargetP1"]), int(cmd["SyncTargetP2"])
            if g1 in (NEUTRAL, *P1_GEARS):
                i.sync_p1 = g1
            else:
                self._reject_sync_target(now_s, 1, g1)
            if g2 in (NEUTRAL, *P2_GEARS):
                i.sync_p2 = g2
            else:
                self._reject_sync_target(now_s, 2, g2)
        if self.ford is not None:        # Ford profile: the torque limits of TransData_1_CG1
            i.torque_request_mode, trq = self.ford.torque_request(now_s)
            if i.torque_request_mode != TorqueRequestMode.NONE:
                i.torque_request_nm = trq
            return
        req = self.receiver.value("TCM_TorqueRequest", now_s)
        if req is None:
            i.torque_request_mode = TorqueRequestMode.NONE
        else:
            i.torque_request_mode = int(req["TorqueRequestMode"])
            i.torque_request_nm = float(req["TorqueRequestValue"])

    def _apply_driver(self, d: DriverInputs) -> None:
        i = self.inputs
        i.app = d.app
        i.brake = d.brake
        i.grade_rad = d.grade_rad
        i.park = d.lever == Lever.P
        i.ambient_c = d.ambient_c
        self.powertrain.set_inputs(i)

    # ---- what the plant sends ---------------------------------------------------------------
    def _due_frames(self, now_s: float) -> list[can.Message]:
        now_ms = int(round(now_s * 1000))
        out = []
        for name, sch in self.schedule.items():
            if now_ms >= sch.next_ms:
                out.append(self.encoder.encode(name, self._signals(name), now_s))
                sch.next_ms += sch.cycle_ms * max(1, (now_ms - sch.next_ms) // sch.cycle_ms + 1)
        if self.ford is not None:
            out.extend(self.ford.due_frames(now_s, self))
        self.frames_sent += len(out)
        return out

    def _signals(self, name: str) -> dict[str, float]:
        pt = self.powertrain
        d = self.driver_now
        if name == "ECM_EngineData":
            return {
                "EngineRunning": 0 if pt.stalled else 1,
                "IdleActive": int(pt.idle_active),
                "TorqueInterventionActive": int(pt.intervention_active),
                "EngineSpeed": pt.omega_engine_rad_s * RPM_PER_RAD_S,
                "EngineTorqueActual": pt.engine_torque_net_nm,
                "EngineTorqueDriverDemand": pt.driver_demand_net_nm(),
                "AccelPedalPosition": 100.0 * d.app,
            }
        if name == "ECM_EngineTemp":
            return {"EngineCoolantTemp": pt.params["engine.coolant_temp_c"], "AmbientAirTemp": d.ambient_c}
        if name == "ABS_VehicleData":
            return {
                "BrakePedalPressed": int(d.brake > 0.02),
                "VehicleSpeed": abs(pt.v_vehicle_m_s) * MS_TO_KMH,
                "BrakePedalPosition": 100.0 * d.brake,
                "SteeringWheelAngle": math.degrees(d.steering_rad),
                "VehicleAccelLong": self._accel_m_s2,
            }
        if name == "GSM_Lever":
            return {"LeverPosition": int(d.lever), "TipUp": int(d.tip_up), "TipDown": int(d.tip_down)}
        if name == "HIL_ShaftSpeeds":
            return {
                "InputShaft1Speed": abs(pt.omega_p1_rad_s) * RPM_PER_RAD_S,
                "InputShaft2Speed": abs(pt.omega_p2_rad_s) * RPM_PER_RAD_S,
                "OutputShaftSpeed": pt.omega_output_s1_rad_s * RPM_PER_RAD_S,
            }
        if name == "HIL_ActuatorFeedback":
            return {
                "SyncEngagedP1": pt.sync_engaged(1),
                "SyncEngagedP2": pt.sync_engaged(2),
                "ClutchForceC1Actual": pt.force_c1_n,
                "ClutchForceC2Actual": pt.force_c2_n,
                "ClutchTempC1": pt.clutch_temp_c1_c,
                "ClutchTempC2": pt.clutch_temp_c2_c,
            }
        raise KeyError(name)


__all__ = ["PlantNode", "DriverInputs", "PlantEvent", "CommandLoss", "SYNCHRONIZING", "TX_MESSAGES", "RX_MESSAGES"]
