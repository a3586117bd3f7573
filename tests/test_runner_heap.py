"""The lockstep runner and the garbage collector.

A session freezes the heap it finds (``gc.freeze``) while the drive runs, so that full collections
do not rescan ~170k start-up objects every two or three runs of a sweep, and gives it back at the
end. That is only sound if a run leaves no cyclic garbage behind: frozen again by the next run,
cycles would never be collected. These tests hold both.
"""
from __future__ import annotations

import gc

from hil.rig.runner import LockstepSession, run_lockstep
from hil.rig.scenario import load_scenario, parse_scenario

SHORT_WITH_FAULTS = """
name = "heap"
duration_s = 1.5
app_pct = [[0.0, 0.0], [0.2, 40.0]]
[[faults]]
message = "ABS_VehicleData"
kind = "drop"
start_s = 0.5
end_s = 0.8
[[faults]]
message = "ECM_EngineData"
signal = "EngineSpeed"
kind = "stuck_at"
value = 900.0
start_s = 1.0
end_s = 1.2
"""


def _cyclic_garbage_of(fn) -> list:
    gc.collect()
    saved = gc.get_debug()
    gc.set_debug(gc.DEBUG_SAVEALL)
    try:
        fn()
        gc.collect()
        return [type(o).__qualname__ for o in gc.garbage]
    finally:
        gc.set_debug(saved)
        gc.garbage.clear()


def test_a_run_leaves_no_cyclic_garbage():
    scenario = parse_scenario(SHORT_WITH_FAULTS)
    run_lockstep(scenario)                     # codec generated, numba loaded: only the run is seen
    garbage = _cyclic_garbage_of(lambda: run_lockstep(scenario).fault_events.summary())
    assert garbage == [], sorted(set(garbage))


def test_the_heap_is_frozen_only_while_a_drive_runs():
    assert gc.get_freeze_count() == 0
    session = LockstepSession(load_scenario("case1"))
    try:
        assert session.step()
        assert gc.get_freeze_count() > 0
    finally:
        session.close()
    assert gc.get_freeze_count() == 0
    session.close()                            # twice: nothing more to give back
    assert gc.get_freeze_count() == 0


def test_a_heap_someone_else_froze_is_left_as_it_is():
    gc.freeze()
    try:
        n = gc.get_freeze_count()
        run_lockstep(parse_scenario(SHORT_WITH_FAULTS))
        # not unfrozen by the run (that would empty it); a few frozen objects may die meanwhile
        # (freed by another thread: pytest-xdist's execnet channel), which leaves them too
        assert gc.get_freeze_count() >= 0.99 * n
    finally:
        gc.unfreeze()
