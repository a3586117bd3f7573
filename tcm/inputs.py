"""CAN in -> typed TCM inputs (SI, with validity), like openpilot's carstate.

The receiver (dbc.Receiver) owns counters, checksums and timeouts; this module only turns the
last valid values into SI quantities and says which groups are valid.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from dbc import Receiver
from dbc.enums import SYNCHRONIZING, Lever

RAD_S_PER_RPM = 2.0 * math.pi / 60.0

RX_MESSAGES = ("ECM_EngineData", "ECM_EngineTemp", "ABS_VehicleData", "GSM_Lever",
               "HIL_ShaftSpeeds", "HIL_ActuatorFeedback")


class TcmInputs(NamedTuple):
    """What the TCM knows at one cycle, immutable. (A NamedTuple rather than a frozen dataclass:
    built every 10 ms with 31 fields, it costs a tenth of the dataclass's per-field
    ``object.__setattr__``; ``_replace`` makes a changed copy.)"""
    t_s: float
    omega_engine_rad_s: float = 0.0
    torque_engine_nm: float = 0.0          # net crank torque actual
    torque_demand_nm: float = 0.0          # driver demand before intervention
    app: float = 0.0                       # 0..1
    engine_running: bool = True
    idle_active: bool = False              # ECM: its idle governor adds torque (actual above demand)
    intervention_active: bool = False      # ECM: a torque request is being applied (actual off demand)
    engine_rx_s: float | None = None       # receive time of the ECM_EngineData frame in use
    v_vehicle_m_s: float = 0.0             # ABS: a magnitude
    accel_vehicle_m_s2: float = 0.0        # ABS: signed, along the car's forward axis
    brake: float = 0.0                     # 0..1
    brake_pressed: bool = False
    steering_rad: float = 0.0
    lever: Lever = Lever.P
    tip_up: bool = False
    tip_down: bool = False
    omega_in1_rad_s: float = 0.0
    omega_in2_rad_s: float = 0.0
    omega_out_rad_s: float = 0.0
    shafts_rx_s: float | None = None       # receive time of the HIL_ShaftSpeeds frame in use
    force_c1_n: float = 0.0
    force_c2_n: float = 0.0
    sync_p1: int = 0                       # engaged gear code, 8 = synchronizing
    sync_p2: int = 0
    coolant_c: float = 90.0
    ambient_c: float = 20.0
    engine_valid: bool = False
    vehicle_valid: bool = False
    lever_valid: bool = False
    shafts_valid: bool = False
    feedback_valid: bool = False

    def omega_in(self, shaft: int) -> float:
        return self.omega_in1_rad_s if shaft == 1 else self.omega_in2_rad_s

    def sync(self, shaft: int) -> int:
        return self.sync_p1 if shaft == 1 else self.sync_p2

    def force(self, shaft: int) -> float:
        """Actual normal force of the clutch on ``shaft`` (1: C1, 2: C2), from the feedback."""
        return self.force_c1_n if shaft == 1 else self.force_c2_n


def read_inputs(rx: Receiver, now_s: float, last: TcmInputs | None = None) -> TcmInputs:
    """Build the inputs from the receiver; an invalid group keeps its last good values, flagged."""
    prev = last if last is not None else TcmInputs(t_s=now_s)
    kw = {}
    eng = rx.value("ECM_EngineData", now_s)
    if eng is not None:
        kw.update(omega_engine_rad_s=eng["EngineSpeed"] * RAD_S_PER_RPM,
                  torque_engine_nm=float(eng["EngineTorqueActual"]),
                  torque_demand_nm=float(eng["EngineTorqueDriverDemand"]),
                  app=eng["AccelPedalPosition"] / 100.0,
                  engine_running=bool(eng["EngineRunning"]), idle_active=bool(eng["IdleActive"]),
                  intervention_active=bool(eng["TorqueInterventionActive"]),
                  engine_rx_s=rx.last_rx("ECM_EngineData"))
    temp = rx.value("ECM_EngineTemp", now_s)
    if temp is not None:
        kw.update(coolant_c=float(temp["EngineCoolantTemp"]), ambient_c=float(temp["AmbientAirTemp"]))
    veh = rx.value("ABS_VehicleData", now_s)
    if veh is not None:
        kw.update(v_vehicle_m_s=veh["VehicleSpeed"] / 3.6, accel_vehicle_m_s2=float(veh["VehicleAccelLong"]),
                  brake=veh["BrakePedalPosition"] / 100.0,
                  brake_pressed=bool(veh["BrakePedalPressed"]),
                  steering_rad=math.radians(veh["SteeringWheelAngle"]))
    gsm = rx.value("GSM_Lever", now_s)
    lever_ok = False
    if gsm is not None:
        try:
            lever = Lever(int(gsm["LeverPosition"]))
            lever_ok = lever != Lever.INVALID
        except ValueError:
            lever = Lever.INVALID
        if lever_ok:
            kw.update(lever=lever, tip_up=bool(gsm["TipUp"]), tip_down=bool(gsm["TipDown"]))
    sh = rx.value("HIL_ShaftSpeeds", now_s)
    if sh is not None:
        kw.update(omega_in1_rad_s=sh["InputShaft1Speed"] * RAD_S_PER_RPM,
                  omega_in2_rad_s=sh["InputShaft2Speed"] * RAD_S_PER_RPM,
                  omega_out_rad_s=sh["OutputShaftSpeed"] * RAD_S_PER_RPM, shafts_rx_s=rx.last_rx("HIL_ShaftSpeeds"))
    fb = rx.value("HIL_ActuatorFeedback", now_s)
    if fb is not None:
        kw.update(force_c1_n=float(fb["ClutchForceC1Actual"]), force_c2_n=float(fb["ClutchForceC2Actual"]),
                  sync_p1=int(fb["SyncEngagedP1"]), sync_p2=int(fb["SyncEngagedP2"]))
    return prev._replace(t_s=now_s, engine_valid=eng is not None, vehicle_valid=veh is not None,
                         lever_valid=lever_ok, shafts_valid=sh is not None, feedback_valid=fb is not None, **kw)


__all__ = ["TcmInputs", "read_inputs", "RX_MESSAGES", "SYNCHRONIZING", "RAD_S_PER_RPM"]
