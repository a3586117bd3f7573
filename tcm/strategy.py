"""Strategy: which gear -- the shift schedule, the preselection, the road load, the target gear.

:class:`Strategy` owns the road-load estimate (:class:`~tcm.roadload.RoadLoad`, updated once per
cycle by the controller) and holds no other state: its answers are functions of the inputs, the
gear asked about and what it reads (read only) from the driver intent (the mode, a tip's
manual target), the signal validation (the guard's output speed) and protection (limp-home).
"""
from __future__ import annotations

from dbc.enums import DriveMode

from .calibration import Calibration
from .driver import DriverIntent, forced_manual_gear
from .inputs import TcmInputs
from .protection import Protection
from .roadload import RoadLoad
from .schedule import desired_gear, preselect_while_driving, shaft_of, start_gear
from .signals import SignalValidation


class Strategy:
    """Schedule, preselection, road load, target gear."""

    def __init__(self, cal: Calibration, signals: SignalValidation, driver: DriverIntent, protection: Protection):
        self.cal = cal
        self.signals = signals
        self.driver = driver
        self.protection = protection
        self.road = RoadLoad(cal)

    def schedule_table(self):
        """The shift schedule the driver's mode selects (S: the sport table, else D's)."""
        return self.cal.schedule_sport if self.driver.s.mode == DriveMode.S else self.cal.schedule

    def preselect_beside(self, gear: int) -> int:
        """Gear for the free shaft with ``gear`` engaged (table 4.1), never one that would spin
        that shaft past preselect_max_shaft_rpm at the guard's output speed."""
        return preselect_while_driving(gear, self.cal, self.signals.guard_shaft_speed(gear))

    def start_gear(self, app: float, inp: TcmInputs, reverse: bool) -> int:
        """Gear to engage while rolling: by the schedule, but never one that over-revs."""
        g = start_gear(self.cal, app, inp.v_vehicle_m_s)
        if self.protection.s.degraded and not reverse:
            g = max(g, self.cal.limp.launch_gear)    # limp-home holds the gear it starts in
        while g < 6 and self.signals.overrevs(g):
            g += 1
        return g

    def rolling_gear(self, inp: TcmInputs, g: int, reverse: bool, force_n: list[float]) -> int:
        """The gear a car rolling in STANDSTILL waits in, its clutch open: the schedule's, step by
        step from ``g`` (its hysteresis counted from there), never one that over-revs; limp-home
        and a creeping clutch (its command in ``force_n``) keep ``g``. A car that kept the gear of
        a shift given up would launch in it later."""
        cal = self.cal
        if reverse or self.protection.s.limp or not 1 <= g <= 6 or force_n[shaft_of(g) - 1] > 0.0:
            return g
        table = self.schedule_table()
        for _ in range(5):
            w = desired_gear(cal, g, inp.app, inp.v_vehicle_m_s, table)
            if w == g or (w < g and self.signals.overrevs(w)):
                break
            g = w
        if self.protection.s.degraded:
            g = max(g, cal.limp.launch_gear)            # as start_gear: limp-home's launch gear
        return g

    def wanted_gear(self, inp: TcmInputs, g: int, reverse: bool) -> int:
        """The gear wanted in DRIVE in ``g``: the driver's tip (or the engine's protection) in
        manual, else the schedule's next gear, not upshifting while braking or on a climb the next
        gear would not pull."""
        cal = self.cal
        if reverse or not 1 <= g <= 6:
            return g
        if self.driver.manual(inp):
            return self.driver.s.manual_target or forced_manual_gear(g, inp.omega_engine_rad_s, cal)
        table = self.schedule_table()
        want = desired_gear(cal, g, inp.app, inp.v_vehicle_m_s, table)
        if want > g and inp.brake_pressed and cal.schedule.inhibit_upshift_braking:
            return g              # braking: the car slows, an upshift now would be undone at once
        if want > g and self.road.climb_holds_gear(inp, g, want):
            return g              # a climb the next gear would not pull: it would slow to the down line
        return want

    def downshift_target(self, inp: TcmInputs, g: int, reverse: bool) -> int:
        """The gear a downshift from ``g`` goes to: the next lower, or, power-on in D or S with
        shift.skip_downshifts, the lowest gear the schedule's down lines step to now if that gear
        is on the other shaft (a DCT shifts between its shafts, so 6-3 is one shift; 6-4 is not),
        else the one above it, on the other shaft; never one that over-revs. The synchronizer
        moves the skipped-to gear in on the free shaft in the shift's PRESELECT."""
        cal = self.cal
        if not cal.shift.skip_downshifts or self.driver.manual(inp) or reverse \
                or inp.app * 100.0 <= cal.launch.app_min_pct:
            return g - 1
        table = self.schedule_table()
        low = g - 1
        while low > 1 and desired_gear(cal, low, inp.app, inp.v_vehicle_m_s, table) < low:
            low -= 1
        for target in range(low, g - 2):
            if shaft_of(target) != shaft_of(g) and not self.signals.overrevs(target):
                return target
        return g - 1
