"""A light in-process bus for the lockstep runner: python-can's ``virtual`` without the copies.

``can.Bus(interface="lockstep", channel="x")`` (registered through python-can's ``can.interface``
entry point) gives a :class:`can.BusABC` like the ``virtual`` interface: every bus instance on the
same channel receives what the others send, in order, never its own frames (unless
``receive_own_messages``), with the sender's timestamp (``preserve_timestamps`` is how the
lockstep clock works). Two differences, both on purpose:

* a frame is **not copied** per receiver: python-can's virtual bus deep-copies each
  :class:`can.Message` for every receiver (a third of the closed loop's time, ``bench/closed_loop.py``).
  Here every receiver gets the same object, so a receiver must not change a frame it received;
  our nodes and the runner only read them. ``copy_frames=True`` restores the copies.
* delivery is a plain :class:`collections.deque` per receiver (no locks, no thread wake-ups): the
  lockstep runner is one thread. Use ``virtual`` to share a bus between threads.

The usual python-can semantics hold: ``recv(timeout)`` with hardware filters applied in software by
:class:`can.BusABC`, ``send`` raising :class:`can.CanOperationError` after ``shutdown``, and
``drain()`` (not in python-can: every frame waiting now, without blocking) for the runner.
"""
from __future__ import annotations

import copy
import time
from collections import deque
from typing import Any

import can

__all__ = ["LockstepBus"]

_channels: dict[Any, list[LockstepBus]] = {}


class LockstepBus(can.BusABC):
    def __init__(self, channel: Any = "lockstep", receive_own_messages: bool = False,
                 preserve_timestamps: bool = True, copy_frames: bool = False, **kwargs: Any) -> None:
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel_info = f"lockstep bus {channel!r}"
        self._channel = channel
        self._own = receive_own_messages
        self._preserve = preserve_timestamps
        self._copy = copy_frames
        self._queue: deque[can.Message] = deque()
        self._open = True
        self._peers = _channels.setdefault(channel, [])
        self._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("the lockstep bus is shut down")
        if not self._preserve:
            msg.timestamp = time.time()
        for peer in self._peers:
            if peer is not self or self._own:
                peer._queue.append(copy.deepcopy(msg) if self._copy else msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._queue:
            return self._queue.popleft(), False
        if timeout:
            time.sleep(timeout)        # nobody can send meanwhile in a single-threaded lockstep
            if self._queue:
                return self._queue.popleft(), False
        return None, False

    def drain(self) -> list[can.Message]:
        """Every frame waiting now (filters applied), oldest first."""
        q = self._queue
        if not q:
            return []
        out = list(q)
        q.clear()
        if self._filters:
            out = [m for m in out if self._matches_filters(m)]
        return out

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            try:
                self._peers.remove(self)
            except ValueError:
                pass
            if not self._peers:
                _channels.pop(self._channel, None)
        super().shutdown()
