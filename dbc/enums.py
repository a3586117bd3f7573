"""Enumerations of the HS-CAN contract, one per VAL_ table of the DBC.

They mirror the value tables of ``dct_hscan.dbc`` exactly (a test checks it), so control code
speaks in names and only the codec sees the raw numbers.
"""
from enum import IntEnum


class Lever(IntEnum):
    """GSM_Lever.LeverPosition."""
    P = 0
    R = 1
    N = 2
    D = 3
    S = 4
    M = 5
    INVALID = 15


class Gear(IntEnum):
    """TCM_Status.CurrentGear / TargetGear; also the gear codes of the synchronizer signals."""
    NEUTRAL = 0
    G1 = 1
    G2 = 2
    G3 = 3
    G4 = 4
    G5 = 5
    G6 = 6
    REVERSE = 7
    PARK = 8


#: HIL_ActuatorFeedback.SyncEngagedP1/P2: no gear locked yet, the synchronizer is moving
SYNCHRONIZING = 8


class ShiftPhase(IntEnum):
    """TCM_Status.ShiftPhase."""
    NONE = 0
    PRESELECT = 1
    TORQUE = 2
    INERTIA = 3
    FINISH = 4
    LAUNCH = 5


class DriveMode(IntEnum):
    """TCM_Status.DriveMode."""
    P = 0
    R = 1
    N = 2
    D = 3
    S = 4
    M = 5
    LIMP_HOME = 6


class ShiftType(IntEnum):
    """TCM_Status.ShiftType."""
    NONE = 0
    POWER_ON_UPSHIFT = 1
    POWER_OFF_UPSHIFT = 2
    POWER_ON_DOWNSHIFT = 3
    POWER_OFF_DOWNSHIFT = 4


class TorqueRequestMode(IntEnum):
    """TCM_TorqueRequest.TorqueRequestMode."""
    NONE = 0
    LIMIT = 1
    RAISE = 2


class RefuseReason(IntEnum):
    """TCM_Status.RefuseReason."""
    NONE = 0
    SPEED_TOO_HIGH_FOR_REVERSE = 1
    SPEED_TOO_HIGH_FOR_PARK = 2
    OVER_REV = 3
    LUG = 4
    CLUTCH_OVER_TEMP = 5


#: which enumeration each DBC signal with a value table uses
SIGNAL_ENUMS = {
    ("GSM_Lever", "LeverPosition"): Lever,
    ("TCM_Status", "CurrentGear"): Gear,
    ("TCM_Status", "TargetGear"): Gear,
    ("TCM_Status", "ShiftPhase"): ShiftPhase,
    ("TCM_Status", "DriveMode"): DriveMode,
    ("TCM_Status", "ShiftType"): ShiftType,
    ("TCM_Status", "RefuseReason"): RefuseReason,
    ("TCM_TorqueRequest", "TorqueRequestMode"): TorqueRequestMode,
}
