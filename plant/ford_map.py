"""The Ford profile's mapping table: what the plant sends as which Ford signal, and what it reads.

:data:`TX_MAP` maps each Ford signal the plant sends to a function of the plant state in SI units
(:class:`PlantState`, built by :func:`plant_state`), converted to the Ford signal's unit here;
:data:`RX_MAP` lists the Ford TCM messages the plant reads and what it does with them. Cycle times
come from opendbc's ``ford_lincoln_base_pt.dbc`` where it has the message, and are our choice
otherwise (``cycle_source``). ``docs/ford_profile.md`` shows the same table.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from . import kernel as K
from .physics import RPM_PER_RAD_S

__all__ = [
    "DCT_MESSAGES_KEPT", "MS_TO_KPH", "PlantState", "plant_state", "SignalMap", "MessageMap",
    "TX_MAP", "RxMap", "RX_MAP", "RX_TIMEOUT_CYCLES",
]

#: messages of our contract the plant still sends in the Ford profile (the wired side of the TCM)
DCT_MESSAGES_KEPT = ("GSM_Lever", "HIL_ShaftSpeeds", "HIL_ActuatorFeedback")

MS_TO_KPH = 3.6
_QF_OK = 3           # *_D_Qf "OK" in the VAL_ tables of opendbc's ford_lincoln_base_pt.dbc
_SISTER = "ford_lincoln_base_pt.dbc"
_CHOSEN = "ours (not in either DBC)"


# --------------------------------------------------------------------------
# plant state in SI units
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantState:
    """What the Ford frames are made of, in SI units (pedals as fractions 0..1)."""

    engine_speed_rad_s: float
    engine_torque_nm: float            # net crank torque into the clutch input
    driver_demand_nm: float            # net crank torque the pedal asks for
    pedal: float
    pedal_rate_1_s: float
    brake: float
    vehicle_speed_m_s: float           # signed (negative rolling backwards)
    wheel_speed_rad_s: float           # signed; one lumped driven wheel, no tyre slip
    wheel_torque_nm: float             # halfshaft torque at the wheels (both sides)
    accel_m_s2: float
    coolant_c: float
    ambient_c: float
    steering_rad: float


def plant_state(node: Any, pedal_rate_1_s: float = 0.0) -> PlantState:
    """:class:`PlantState` of a :class:`plant.node.PlantNode` now."""
    pt = node.powertrain
    d = node.driver_now
    x, p = pt.x, pt.p
    return PlantState(
        engine_speed_rad_s=pt.omega_engine_rad_s,
        engine_torque_nm=pt.engine_torque_net_nm,
        driver_demand_nm=pt.driver_demand_net_nm(),
        pedal=float(d.app),
        pedal_rate_1_s=pedal_rate_1_s,
        brake=float(d.brake),
        vehicle_speed_m_s=pt.v_vehicle_m_s,
        wheel_speed_rad_s=float(x[K.X_WW]),
        wheel_torque_nm=float(p[K.P_K3] * x[K.X_PHI3] + p[K.P_C3] * (x[K.X_WD] - x[K.X_WW])),
        accel_m_s2=float(node._accel_m_s2),
        coolant_c=float(pt.params["engine.coolant_temp_c"]),
        ambient_c=float(d.ambient_c),
        steering_rad=float(d.steering_rad),
    )


# --------------------------------------------------------------------------
# the mapping table
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class SignalMap:
    """One Ford signal: its value in the Ford unit as a function of the plant state."""

    signal: str
    quantity: str                      # our quantity, for the documentation
    si_unit: str
    fn: Callable[[PlantState], float]
    conversion: str = ""


@dataclass(frozen=True)
class MessageMap:
    message: str
    cycle_ms: int
    cycle_source: str
    signals: tuple[SignalMap, ...]
    #: signals set to a fixed raw value (quality factors "OK")
    constants: dict[str, int] = field(default_factory=dict)


def _rpm(w: float) -> float:
    return w * RPM_PER_RAD_S


def _kph(v: float) -> float:
    return abs(v) * MS_TO_KPH


_WHEEL = lambda s: abs(s.wheel_speed_rad_s)  # noqa: E731 - one lumped wheel: all four read the same

TX_MAP: tuple[MessageMap, ...] = (
    MessageMap("EngVehicleSpThrottle_CG1", 10, _SISTER + " (EngVehicleSpThrottle)", (
        SignalMap("EngAout_N_Actl", "engine speed", "rad/s", lambda s: _rpm(s.engine_speed_rad_s), "x 60/(2 pi)"),
        SignalMap("Veh_V_ActlEng", "vehicle speed (magnitude)", "m/s", lambda s: _kph(s.vehicle_speed_m_s), "abs(v) x 3.6"),
        SignalMap("ApedPos_Pc_ActlArb", "accelerator pedal", "1", lambda s: 100.0 * s.pedal, "x 100"),
        SignalMap("ApedPos_PcRate_ActlArb", "accelerator pedal rate", "1/s",
                  lambda s: 100.0 * s.pedal_rate_1_s / 1000.0, "x 100 / 1000"),
    ), {"VehVActlEng_D_Qf": _QF_OK, "ApedPosPcActl_D_Qf": _QF_OK}),
    MessageMap("TorqueDataEngFlags", 20, _SISTER, (
        SignalMap("PrplWhlTot_Tq_Actl", "halfshaft torque at the wheels", "N m", lambda s: s.wheel_torque_nm, "1"),
    )),
    MessageMap("EngineData_4_CG1", 10, _CHOSEN + ": 10 ms as our ECM_EngineData", (
        SignalMap("TrnAin_Tq_Actl", "net engine torque (transmission input)", "N m", lambda s: s.engine_torque_nm, "1"),
        SignalMap("TrnAin_Tq_RqWoMdfy", "driver-demand net torque (before TCM intervention)", "N m",
                  lambda s: s.driver_demand_nm, "1"),
    ), {"TrnAinTq_D_Qf": _QF_OK}),
    MessageMap("WheelSpeed_CG1", 10, _SISTER + " (WheelSpeed)", tuple(
        SignalMap(f"Whl{w}_W_Meas", "wheel speed (magnitude)", "rad/s", _WHEEL, "abs(omega_w)")
        for w in ("Fl", "Fr", "Rl", "Rr"))),
    MessageMap("BrakeSysFeatures", 20, _SISTER, (
        SignalMap("Veh_V_ActlBrk", "vehicle speed (magnitude)", "m/s", lambda s: _kph(s.vehicle_speed_m_s), "abs(v) x 3.6"),
    ), {"VehVActlBrk_D_Qf": _QF_OK}),
    MessageMap("BrakeSysFeatures_2", 100, _SISTER, (
        SignalMap("VehLongComp_A_Actl", "longitudinal acceleration", "m/s^2", lambda s: s.accel_m_s2, "1"),
    )),
    MessageMap("EngBrakeData", 20, _SISTER, (
        SignalMap("BpedDrvAppl_D_Actl", "brake pedal applied (> 2 %)", "1",
                  lambda s: 2 if s.brake > 0.02 else 1, "2 Driver_Braking, 1 Driver_Not_Braking"),
    )),
    MessageMap("Engine_Data_6", 100, _SISTER + " (EngineData_6)", (
        SignalMap("EngClnt_Te_Actl", "engine coolant temperature", "degC", lambda s: s.coolant_c, "1"),
    ), {"EngClntTe_D_Qf": _QF_OK}),
    MessageMap("EngineData_3_CG1", 100, _CHOSEN + ": 100 ms as our ECM_EngineTemp", (
        SignalMap("AirAmb_Te_ActlFilt", "ambient air temperature", "degC", lambda s: s.ambient_c, "1"),
    )),
    MessageMap("Steering_Wheel_Data_CG1", 10, _CHOSEN, (
        SignalMap("SteWhlRelCalib_An_Sns", "steering wheel angle", "rad", lambda s: math.degrees(s.steering_rad),
                  "x 180/pi"),
    )),
)


@dataclass(frozen=True)
class RxMap:
    """A Ford TCM message the plant reads; ``cycle_ms`` is assumed (the DBC has none)."""

    message: str
    cycle_ms: int
    cycle_source: str
    signals: tuple[str, ...]
    use: str


RX_MAP: tuple[RxMap, ...] = (
    RxMap("TransData_1_CG1", 20, _CHOSEN, ("TrnAin_Tq_RqFstMx", "TrnAin_Tq_RqSlwMxPrs", "TrnAin_N_RqMxPrtct",
                                            "TrnAinIdl_N_RqMn"),
          "min(TrnAin_Tq_RqFstMx, TrnAin_Tq_RqSlwMxPrs) -> engine torque limit (our TorqueRequestMode Limit, net "
          "crank torque) while the message is fresh; the speed requests are recorded, not applied"),
    RxMap("TransGearData", 20, _SISTER, ("GearPos_D_Trg", "TrnShifActv_B_Actl", "GearLvrPos_D_Actl",
                                         "TrnGbox_Rt_Actl", "GboxOil_Te_Actl"),
          "recorded (FordProfile.tcm), no effect on the physics"),
    RxMap("TransData_2_CG1", 20, _CHOSEN, ("GearPos_D_Actl", "TrnTotTq_Rt_Actl", "TrnGbox_Rt_Pred",
                                           "TrnAout2_Tq_Actl"),
          "recorded (FordProfile.tcm), no effect on the physics"),
)

#: a Ford frame is timed out after this many (assumed) cycles without one, as in our contract
RX_TIMEOUT_CYCLES = 3
