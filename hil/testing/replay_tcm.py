"""``dct-hil replay-tcm``: did my TCM change its behaviour? Process replay for a TCM.

    dct-hil replay-tcm tests/data/reference/ref_launch_upshifts.log.gz
    dct-hil replay-tcm drive.blf --set tcm.shift.torque_phase_s=0.3         # a calibration change
    dct-hil replay-tcm drive.blf --tcm-command "./my_tcm" -i socketcan -c vcan0

A recorded drive holds both sides of the bus. The frames of every message the DBC says a
node other than the TCM sends (ECM, ABS, GSM and the HIL sensor frames) are fed, with their
recorded timing, into a TCM; what the TCM sends is recorded and compared with the TCM frames
of the recording:

* **our TCM** (the default) runs in lockstep with the log: it steps at the times the recorded
  TCM sent its frames (every 10 ms from the first frame if the log has none) and hears every
  plant-side frame recorded up to that instant. On a log made by ``dct-hil run`` the replayed
  frames are byte-identical unless the TCM's code or calibration changed.
* **an external TCM in virtual time** (``--tcm-command CMD --virtual-time``) runs as a process
  tick by tick off the rig's HIL_SimClock, one tick per recorded TCM cycle
  (:mod:`hil.testing.replay_virtual`): no wall clock, so zero tolerances as for ours;
* **an external TCM** (``--tcm-command``) runs as a process on a bus that crosses processes
  (``udp_multicast`` inside a private network namespace, ``socketcan``); the plant-side
  frames are played onto the bus in real time and the TCM's frames are stamped on arrival.
  Real time cannot be byte-exact: an external TCM is judged with looser defaults
  (:func:`external_tolerances`: 50 ms, 5 % of a signal's range, 5 frames).

The comparison (every signal of the TCM's messages except CRC and counter):

* the **first divergence**: the earliest recorded TCM frame whose signal differs from the
  replayed one by more than the signal's tolerance at every replayed frame within
  ``time_tol_s`` of it (time, message, signal, recorded and replayed values); per signal the
  number of diverging frames and the largest difference;
* **shift events** from TCM_Status as each TCM reported them (a shift starts when TargetGear
  differs from CurrentGear, both gears 1-7, and ends when CurrentGear reaches that target),
  matched one to one in order by gear pair: start-time and duration differences;
* **pass/fail**: pass when no signal diverges, every shift is matched, and every matched
  shift starts and lasts within ``shift_tol_s`` of the recorded one.

Exit status 0 pass, 1 fail, 2 unusable input (a clear message, no traceback).
"""
from __future__ import annotations

import dataclasses
import os
import shlex
import time
from typing import Callable, Sequence

import can
import numpy as np

from hil.logs.io import Frames, frames_from_messages, read_frames
from hil.testing.replay_compare import _status_shifts_of, compare, match_shifts, status_shifts
from hil.testing.replay_external import replay_external
from hil.testing.replay_log import TICK_S, _db, plant_frames_by_tick, recorded_stamps, split_log, tick_times
from hil.testing.replay_report import ReplayReport, ReplayTcmError, ShiftEvent, Tolerances, external_tolerances
from hil.testing.replay_report import format_report  # noqa: F401  (the command line's)

# replay_tcm() and our TCM in lockstep with the log are here; the rest of the library: the log split
# by sender (.replay_log), an external TCM in real time (.replay_external), the comparison
# (.replay_compare), tolerances and the report (.replay_report)
__all__ = ["ReplayTcmError", "Tolerances", "ShiftEvent", "ReplayReport", "split_log", "replay_ours",
           "replay_external", "compare", "status_shifts", "replay_tcm"]


def replay_ours(frames: Frames, plant_pos: np.ndarray, ticks: np.ndarray, cal=None,
                tcm_pos: np.ndarray | None = None) -> list[can.Message]:
    """Our TCM stepped at ``ticks`` (log seconds), hearing the plant-side frames at or before each.

    The TCM's clock is the tick's 10 ms slot counted from the first tick (the TCM starts then), so a tick
    jittered by a real-time recording still makes exactly one control cycle; a replayed frame
    carries the time its recorded counterpart (same message, same slot; ``tcm_pos``) has, else
    the tick's."""
    from tcm.calibration import load_calibration
    from tcm.node import TcmNode
    tcm = TcmNode(cal or load_calibration())
    stamps = recorded_stamps(frames, tcm_pos, ticks)
    plant_pos, ends = plant_frames_by_tick(frames, plant_pos, ticks)
    out: list[can.Message] = []
    a = 0
    last_slot = -1
    for i, (t_tick, b) in enumerate(zip(ticks.tolist(), ends)):
        slot = int(round((t_tick - ticks[0]) / TICK_S))
        if slot <= last_slot:       # two recorded ticks in one slot (a late tick caught up)
            slot = last_slot + 1
        last_slot = slot
        now = slot * TICK_S
        heard = [frames.message(int(p)) for p in plant_pos[a:b]]
        a = b
        for m in tcm.step(now, heard):
            m.timestamp = stamps.get((m.arbitration_id, i), t_tick)
            out.append(m)
    return out


def replay_tcm(path: str | os.PathLike, *, tcm_command: Sequence[str] | None = None, cfg: dict | None = None,
               cal=None, tol: Tolerances | None = None, replayed_log: str | None = None,
               progress: Callable[[str], None] | None = None, virtual_time: bool = False) -> ReplayReport:
    frames = read_frames(path)
    db = _db()
    if not len(frames):
        raise ReplayTcmError(f"{path}: no CAN frames in the log")
    plant_pos, tcm_pos = split_log(frames, db)
    if not len(tcm_pos):
        raise ReplayTcmError(f"{path}: the log has no TCM frames (TCM_ClutchCmd, TCM_TorqueRequest, TCM_Status) "
                             "to compare with: record the TCM's side of the bus too")
    if not len(plant_pos):
        raise ReplayTcmError(f"{path}: the log has only TCM frames: nothing to feed the TCM")
    notes = [f"{p}" for p in frames.problems[:5]]
    if frames.n_problems > 5:
        notes.append(f"... {frames.n_problems - 5} more unreadable lines/frames skipped")
    t_wall = time.perf_counter()
    if tcm_command and virtual_time:
        from hil.testing.replay_virtual import replay_virtual
        tol = tol or Tolerances()
        got, more, startup_cycle = replay_virtual(frames, plant_pos, tcm_pos, tick_times(frames, tcm_pos),
                                                  tcm_command, cfg or {}, progress)
        notes += more
        if startup_cycle and tol.skip_s < TICK_S / 2:
            tol = dataclasses.replace(tol, skip_s=TICK_S / 2)
            notes.append("the recording's first TCM cycle (t = 0) is not compared: in virtual time it is the "
                         "start-up tick's, whose frames are not part of the drive")
        label = "external, virtual time: " + shlex.join(list(tcm_command))
        late_s, quiet = None, None
    elif tcm_command:
        tol = tol or external_tolerances()
        got, more, late_s, quiet = replay_external(frames, plant_pos, tcm_command, cfg or {}, progress)
        notes += more
        label = "external: " + shlex.join(list(tcm_command))
    else:
        tol = tol or Tolerances()
        got = replay_ours(frames, plant_pos, tick_times(frames, tcm_pos), cal, tcm_pos)
        label = "ours (lockstep with the log)"
        late_s, quiet = None, None
    wall = time.perf_counter() - t_wall
    recorded = frames.select(tcm_pos)
    replayed = frames_from_messages(got, f"{path} (replayed)")
    if replayed_log:
        from hil.logs.io import write_frames
        write_frames(got, replayed_log)
    identical = None
    if not tcm_command:
        identical = 0
        for fid in np.unique(recorded.can_id).tolist():     # per message, in time order
            a = recorded.data[np.flatnonzero(recorded.can_id == fid)[np.argsort(recorded.t[recorded.can_id == fid], kind="stable")], :8]
            b = replayed.data[np.flatnonzero(replayed.can_id == fid)[np.argsort(replayed.t[replayed.can_id == fid], kind="stable")], :8]
            n = min(len(a), len(b))
            identical += int(np.count_nonzero(np.all(a[:n] == b[:n], axis=1)))
    first, divs, failures = compare(recorded, replayed, tol, db)
    rec_sh = _status_shifts_of(recorded, frames.t0, db)
    rep_sh = _status_shifts_of(replayed, frames.t0, db)
    matches, shift_fail = match_shifts(rec_sh, rep_sh, tol.shift_tol_s)
    if not got:
        failures.insert(0, "the replayed TCM sent no frames")
    return ReplayReport(str(path), label, int(len(plant_pos)), int(len(tcm_pos)), len(got), identical, first,
                        divs, rec_sh, rep_sh, matches, failures + shift_fail, tol, round(wall, 3), notes,
                        None if late_s is None else round(late_s * 1e3, 2), quiet)
