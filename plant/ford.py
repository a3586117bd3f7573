"""Ford CGEA 1.2 PT-CAN bus profile of the plant (``PlantNode(profile="ford")``).

In this profile the plant plays the engine, brake and steering modules of a Ford CGEA 1.2
powertrain CAN as a Ford TCM expects them, with the message and signal definitions of
``opendbc/dbc/ford_cgea1_2_ptcan_2011.dbc`` from the optional ``opendbc`` package (``pip install
"dct-hil[ford]"``; the file is found through ``importlib.resources``, never copied into this
repository). The transmission side -- the clutch and synchronizer actuators, the speed sensors
and the lever, which in a 6DCT250 car are wires to the TCM -- stays on our HIL I/O frames of
``dct_hscan.dbc`` (``TCM_ClutchCmd`` in; ``HIL_ShaftSpeeds``, ``HIL_ActuatorFeedback``,
``GSM_Lever`` out), unchanged. Our own TCM does not run in this profile: it reads
``ECM_EngineData``/``ABS_VehicleData``, which the Ford profile does not send.

What the opendbc DBC really contains (and so what this module can take from it): message ids,
names, signal layouts (all Motorola / big-endian, unsigned), scale, offset and unit. It has **no**
``GenMsgCycleTime`` (cycle times), no ``VAL_`` tables, no senders (every node is ``XXX``), no
ranges (every signal ``[0|0]``) and no counter or checksum algorithm. Hence:

* cycle times come from opendbc's ``ford_lincoln_base_pt.dbc`` where that newer Ford DBC has a
  message of the same name, and are our choice otherwise (:attr:`MessageMap.cycle_source`);
* enumerations (quality factors ``*_D_Qf`` = 3 "OK", ``BpedDrvAppl_D_Actl`` 1/2) follow the
  ``VAL_`` tables of that same sister DBC;
* values are saturated to the raw bit field (the only range the DBC gives);
* alive counters (``*_No_Cnt``) and checksums (``*_No_Cs``) are left at 0: neither this DBC nor
  opendbc's packer defines how to compute them for this bus;
* every signal of a sent message that the table does not map carries physical 0 (the raw value
  nearest to it: ``PrplWhlTot_Tq_LimMn`` 0 N m, not the raw-0 value -131072 N m); the DBC defines
  no initial values.

The mapping is a table (:data:`TX_MAP`): Ford signal name -> function of the plant state in SI
units (:class:`PlantState`), converted to the Ford signal's unit at the boundary. ``docs/
ford_profile.md`` shows the same table.

>>> [m.message for m in TX_MAP][:2]
['EngVehicleSpThrottle_CG1', 'TorqueDataEngFlags']
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import can
import cantools
from cantools.database.can import Database, Message

from dbc.enums import TorqueRequestMode

from . import kernel as K
from .physics import RPM_PER_RAD_S

__all__ = [
    "FORD_DBC_NAME", "DCT_MESSAGES_KEPT", "FordDbcUnavailable", "ford_dbc_path", "load_ford_database",
    "PlantState", "SignalMap", "MessageMap", "RxMap", "TX_MAP", "RX_MAP", "FordEncoder", "FordProfile",
    "plant_state",
]

#: file of the Ford CGEA 1.2 PT-CAN definition inside the ``opendbc`` package
FORD_DBC_NAME = "ford_cgea1_2_ptcan_2011.dbc"

#: messages of our contract the plant still sends in the Ford profile (the wired side of the TCM)
DCT_MESSAGES_KEPT = ("GSM_Lever", "HIL_ShaftSpeeds", "HIL_ActuatorFeedback")

MS_TO_KPH = 3.6
_QF_OK = 3           # *_D_Qf "OK" in the VAL_ tables of opendbc's ford_lincoln_base_pt.dbc
_SISTER = "ford_lincoln_base_pt.dbc"
_CHOSEN = "ours (not in either DBC)"


class FordDbcUnavailable(ImportError):
    """The optional ``opendbc`` package (or the Ford DBC inside it) is not installed."""


def ford_dbc_path() -> Path:
    """Path of ``ford_cgea1_2_ptcan_2011.dbc`` in the installed ``opendbc`` package."""
    try:
        root = resources.files("opendbc")
    except ModuleNotFoundError:
        raise FordDbcUnavailable(
            "the Ford profile needs the optional package opendbc (pip install 'dct-hil[ford]')") from None
    res = root.joinpath("dbc", FORD_DBC_NAME)
    if not res.is_file():
        raise FordDbcUnavailable(f"the installed opendbc package has no dbc/{FORD_DBC_NAME} ({root})")
    return Path(str(res))


@lru_cache(maxsize=1)
def load_ford_database() -> Database:
    """The opendbc Ford CGEA 1.2 PT-CAN DBC through cantools (``strict=True``); cached, read-only."""
    db = cantools.database.load_file(str(ford_dbc_path()), database_format="dbc", strict=True)
    assert isinstance(db, Database)
    return db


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


# --------------------------------------------------------------------------
# codec
# --------------------------------------------------------------------------

class FordEncoder:
    """Frames of the Ford DBC through cantools: physical values -> raw, saturated to the bit field.

    Signals not given, NaN and inf carry physical 0 (the raw value nearest to it, within the bit
    field; the DBC defines no initial values). Saturated or replaced values are counted in
    :attr:`saturations` (message -> count).

    >>> enc = FordEncoder()
    >>> f = enc.encode("EngVehicleSpThrottle_CG1", {"EngAout_N_Actl": 812.0}, 0.0)
    >>> enc.db.decode_message(f.arbitration_id, f.data)["EngAout_N_Actl"]
    812
    >>> enc.db.decode_message(f.arbitration_id, f.data)["ApedPos_PcRate_ActlArb"]   # not given: 0
    0.0
    """

    def __init__(self, db: Database | None = None) -> None:
        self.db = load_ford_database() if db is None else db
        self.saturations: dict[str, int] = {}

    def encode(self, message: str, values: dict[str, float], timestamp_s: float) -> can.Message:
        msg: Message = self.db.get_message_by_name(message)
        raw: dict[str, int] = {}
        replaced = 0
        for sig in msg.signals:
            lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed \
                else (0, (1 << sig.length) - 1)
            v = values.get(sig.name)
            x = 0.0 if v is None else float(v)
            if not math.isfinite(x):
                x = 0.0
                replaced += 1
            r = round((x - sig.offset) / sig.scale)
            if r < lo or r > hi:
                r = lo if r < lo else hi
                if v is not None:
                    replaced += 1
            raw[sig.name] = int(r)
        unknown = set(values) - {s.name for s in msg.signals}
        if unknown:
            raise KeyError(f"{message}: unknown signal(s) {sorted(unknown)}")
        if replaced:
            self.saturations[message] = self.saturations.get(message, 0) + replaced
        data = msg.encode(raw, scaling=False, padding=False, strict=False)
        return can.Message(timestamp=timestamp_s, arbitration_id=msg.frame_id, is_extended_id=False,
                           dlc=msg.length, data=data)


@dataclass
class _Rx:
    rx: RxMap
    frame_id: int
    timeout_s: float
    values: dict[str, float] | None = None
    last_rx_s: float | None = None
    accepted: int = 0


class FordProfile:
    """The Ford side of a :class:`plant.node.PlantNode` in the ``ford`` profile.

    ``feed(frame, now_s)`` takes the Ford TCM's frames (True when the id is a Ford one),
    ``torque_request(now_s)`` turns ``TransData_1_CG1`` into our torque request,
    ``due_frames(now_s, node)`` sends the :data:`TX_MAP` messages at their cycle times.
    """

    def __init__(self, db: Database | None = None) -> None:
        self.db = load_ford_database() if db is None else db
        self.encoder = FordEncoder(self.db)
        self._next_ms = {m.message: 0 for m in TX_MAP}
        self._rx: dict[int, _Rx] = {}
        for r in RX_MAP:
            fid = self.db.get_message_by_name(r.message).frame_id
            self._rx[fid] = _Rx(r, fid, RX_TIMEOUT_CYCLES * r.cycle_ms / 1000.0)
        self._ford_ids = frozenset(m.frame_id for m in self.db.messages)
        self._by_name = {r.rx.message: r for r in self._rx.values()}
        self.rx_errors = 0
        self.frames_sent = 0
        self._last_pedal: tuple[float, float] | None = None
        self.pedal_rate_1_s = 0.0

    # ---- what the Ford TCM sends ------------------------------------------------------------
    def feed(self, frame: can.Message, now_s: float) -> bool:
        """Take ``frame`` if it has a Ford id (True), else leave it to our receiver (False)."""
        if frame.is_extended_id or frame.arbitration_id not in self._ford_ids:
            return False
        r = self._rx.get(frame.arbitration_id)
        if r is None:                       # another Ford message: not for the plant
            return True
        msg = self.db.get_message_by_frame_id(frame.arbitration_id)
        if frame.is_remote_frame or frame.is_error_frame or len(frame.data) != msg.length:
            self.rx_errors += 1
            return True
        try:
            r.values = msg.decode(bytes(frame.data), decode_choices=False, scaling=True)
        except Exception:                   # noqa: BLE001 - never raise on bus input
            self.rx_errors += 1
            return True
        r.last_rx_s = now_s
        r.accepted += 1
        return True

    def value(self, message: str, now_s: float) -> dict[str, float] | None:
        """Last values of a received Ford message, None if never received or timed out."""
        r = self._by_name[message]
        if r.values is None or r.last_rx_s is None or now_s - r.last_rx_s > r.timeout_s + 1e-9:
            return None
        return r.values

    @property
    def tcm(self) -> dict[str, dict[str, float] | None]:
        """Last values of every Ford TCM message read (None: never received), regardless of age."""
        return {name: r.values for name, r in self._by_name.items()}

    def torque_request(self, now_s: float) -> tuple[int, float]:
        """``(TorqueRequestMode, net crank torque)`` from ``TransData_1_CG1``."""
        v = self.value("TransData_1_CG1", now_s)
        if v is None:
            return int(TorqueRequestMode.NONE), 0.0
        return int(TorqueRequestMode.LIMIT), float(min(v["TrnAin_Tq_RqFstMx"], v["TrnAin_Tq_RqSlwMxPrs"]))

    # ---- what the plant sends ---------------------------------------------------------------
    def _pedal_rate(self, now_s: float, pedal: float) -> float:
        last = self._last_pedal
        if last is not None and now_s > last[0]:
            self.pedal_rate_1_s = (pedal - last[1]) / (now_s - last[0])
        self._last_pedal = (now_s, pedal)
        return self.pedal_rate_1_s

    def due_frames(self, now_s: float, node: Any) -> list[can.Message]:
        now_ms = int(round(now_s * 1000))
        rate = self._pedal_rate(now_s, float(node.driver_now.app))
        state: PlantState | None = None
        out = []
        for m in TX_MAP:
            nxt = self._next_ms[m.message]
            if now_ms < nxt:
                continue
            if state is None:
                state = plant_state(node, rate)
            out.append(self.encoder.encode(m.message, self.signals(m, state), now_s))
            self._next_ms[m.message] = nxt + m.cycle_ms * max(1, (now_ms - nxt) // m.cycle_ms + 1)
        self.frames_sent += len(out)
        return out

    @staticmethod
    def signals(m: MessageMap, state: PlantState) -> dict[str, float]:
        """Physical values (Ford units) of the mapped signals of ``m``."""
        values: dict[str, float] = {s.signal: s.fn(state) for s in m.signals}
        values.update(m.constants)
        return values

