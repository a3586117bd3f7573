"""A recorded drive as replay-tcm sees it: its frames split by sender (the DBC's: the TCM's, and
the plant side it feeds), and the times the replayed TCM steps.
"""
from __future__ import annotations

import math

import numpy as np

from hil.logs.io import FLAG_ERR, FLAG_EXT, FLAG_RTR, Frames

#: the TCM's control cycle [s]
TICK_S = 0.01


def _db():
    from dbc import load_database
    return load_database()


def tcm_frame_ids(db=None) -> set[int]:
    db = db or _db()
    return {m.frame_id for m in db.messages if "TCM" in m.senders}


def split_log(frames: Frames, db=None) -> tuple[np.ndarray, np.ndarray]:
    """Positions of (plant-side frames, TCM frames): by the DBC sender of each frame's id.

    Frames with an id not in the DBC (and error or remote frames) are plant-side: the TCM
    saw them on the bus too, so it hears them in the replay. The clock and acknowledgements of a
    recording made in virtual time are neither: a replay makes its own."""
    from dbc import VIRTUAL_TIME_MESSAGES
    db = db or _db()
    ids = np.fromiter(tcm_frame_ids(db), dtype=np.uint32)
    vt = np.fromiter((db.get_message_by_name(n).frame_id for n in VIRTUAL_TIME_MESSAGES), dtype=np.uint32)
    std = (frames.flags & (FLAG_EXT | FLAG_RTR | FLAG_ERR)) == 0
    is_vt = np.isin(frames.can_id, vt) & std
    is_tcm = np.isin(frames.can_id, ids) & std & ~is_vt
    return np.flatnonzero(~is_tcm & ~is_vt), np.flatnonzero(is_tcm)


def tick_times(frames: Frames, tcm_pos: np.ndarray) -> np.ndarray:
    """When the replayed TCM steps (log seconds): when the recorded TCM sent TCM_ClutchCmd,
    else every 10 ms from the first frame to the last."""
    db = _db()
    cmd_id = db.get_message_by_name("TCM_ClutchCmd").frame_id
    if len(tcm_pos):
        t = frames.t[tcm_pos][frames.can_id[tcm_pos] == cmd_id]
        if len(t):
            return np.sort(t)
    if not len(frames):
        return np.zeros(0)
    n = int(math.floor((frames.t[-1] - frames.t0) / TICK_S + 1e-9)) + 1
    return frames.t0 + TICK_S * np.arange(n)


def recorded_stamps(frames: Frames, tcm_pos: np.ndarray | None, ticks: np.ndarray) -> dict[tuple[int, int], float]:
    """(id, index of the nearest tick) -> the time of the recorded TCM frame of that message in that
    cycle: the time a replayed frame takes from its recorded counterpart."""
    stamps: dict[tuple[int, int], float] = {}
    if tcm_pos is None or not len(tcm_pos) or not len(ticks):
        return stamps
    t_tcm = frames.t[tcm_pos]
    if len(ticks) > 1:
        near = np.clip(np.searchsorted(ticks, t_tcm), 1, len(ticks) - 1)
        near = np.where(np.abs(ticks[near - 1] - t_tcm) <= np.abs(ticks[near] - t_tcm), near - 1, near)
    else:
        near = np.zeros(len(t_tcm), int)
    for fid, k, t in zip(frames.can_id[tcm_pos].tolist(), near.tolist(), t_tcm.tolist()):
        stamps.setdefault((fid, k), t)
    return stamps


def plant_frames_by_tick(frames: Frames, plant_pos: np.ndarray, ticks: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """The plant-side positions in time order, and for each tick the end of those recorded at or
    before it (``positions[a:ends[i]]``: what the TCM hears by tick i since the last it heard)."""
    t_plant = frames.t[plant_pos]
    order = np.argsort(t_plant, kind="stable")
    return plant_pos[order], np.searchsorted(t_plant[order], ticks, side="right").tolist()
