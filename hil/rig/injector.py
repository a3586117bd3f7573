"""The fault injector: every frame a node sends passes :meth:`FaultInjector.apply` before it
reaches the bus; one stage per listed fault (:mod:`hil.rig.faults` says what each kind does), applied
in order, each to what the previous ones left."""
from __future__ import annotations

import math
import random
from collections import deque
from typing import Any

import can

from dbc import frame_crc, load_database, with_alive_counter
from dbc.database import e2e_signal_names
from hil.rig.faults import (_EPS, DUT_NODE, FLOOD_FRAMES_PER_S_AT_100, Fault, FaultError, FaultEvent, FaultLog, _signal,
                             _stuck_raw, _summary)


def _copy(m: can.Message, data: bytes | bytearray, dlc: int | None = None,
          timestamp: float | None = None) -> can.Message:
    return can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       dlc=len(data) if dlc is None else dlc, data=bytes(data),
                       timestamp=m.timestamp if timestamp is None else timestamp, channel=m.channel)


class _Call:
    """What a stage may ask about the current ``apply`` call."""

    def __init__(self, injector: "FaultInjector", frames: list[can.Message], now_s: float):
        self.injector = injector
        self.frames = frames
        self.now_s = now_s
        self.ids = {m.arbitration_id for m in frames}
        self._roots: set[int] | None = None

    def from_sender_of(self, frame_id: int) -> bool:
        """Whether this call carries frames of the node that sends ``frame_id``."""
        if frame_id in self.ids:
            return True
        inj = self.injector
        if self._roots is None:
            self._roots = {inj._find(i) for i in self.ids}
        return frame_id in inj._parent and inj._find(frame_id) in self._roots


class _Stage:
    holds = False

    def __init__(self, fault: Fault, db):
        self.fault = fault
        self.frame_id = db.get_message_by_name(fault.message).frame_id if fault.message else None
        self.on = False
        self.dropped = self.delayed = self.altered = self.added = 0
        self.first_s: float | None = None
        self.begin()

    @property
    def pending(self) -> bool:
        return False

    def begin(self) -> None:
        pass

    def end(self) -> None:
        pass

    def _hit(self, now_s: float) -> None:
        if self.first_s is None:
            self.first_s = now_s

    def process(self, frames: list[can.Message], call: _Call) -> list[can.Message]:
        if not self.on:
            return frames
        out = []
        fid = self.frame_id
        for m in frames:
            if m.arbitration_id != fid:
                out.append(m)
                continue
            new = self.frame(m, call.now_s)
            self._hit(call.now_s)
            if new is None:
                self.dropped += 1
            else:
                self.altered += 1
                out.append(new)
        return out

    def frame(self, m: can.Message, now_s: float) -> can.Message | None:
        raise NotImplementedError


class _Drop(_Stage):
    def frame(self, m, now_s):
        return None


class _BurstLoss(_Stage):
    def begin(self):
        self.window = -1
        self.lost = 0

    def process(self, frames, call):
        if not self.on:
            return frames
        f = self.fault
        n = int(math.floor((call.now_s - f.start_s) / f.period_s + _EPS))
        if n != self.window:
            self.window, self.lost = n, 0
        out = []
        for m in frames:
            if m.arbitration_id == self.frame_id and self.lost < f.burst_frames:
                self.lost += 1
                self.dropped += 1
                self._hit(call.now_s)
                continue
            out.append(m)
        return out


class _FreezeCounter(_Stage):
    def begin(self):
        self.frozen = None

    def frame(self, m, now_s):
        data = bytearray(m.data)
        if len(data) < 8:       # shortened by an earlier wrong_dlc: no counter to freeze
            return m
        if self.frozen is None:
            self.frozen = data[1] & 0x0F
        return _copy(m, with_alive_counter(m.arbitration_id, data, self.frozen))


class _SkipCounter(_Stage):
    def begin(self):
        self.next = None

    def frame(self, m, now_s):
        data = bytearray(m.data)
        if len(data) < 8:
            return m
        if self.next is None:
            self.next = ((data[1] & 0x0F) + 1) & 0x0F     # the sender's previous frame had this - 2
        counter, self.next = self.next, (self.next + 2) & 0x0F
        return _copy(m, with_alive_counter(m.arbitration_id, data, counter))


class _BadChecksum(_Stage):
    def frame(self, m, now_s):
        data = bytearray(m.data)
        if not data:
            return m
        data[0] ^= 0xFF
        return _copy(m, data)


class _WrongDlc(_Stage):
    def frame(self, m, now_s):
        n = self.fault.dlc
        return _copy(m, bytes(m.data[:n]).ljust(n, b"\0"), dlc=n)


class _SignalValue(_Stage):
    """freeze_value and stuck_at: decode raw, set the signal, encode, keep the counter, new CRC."""

    def __init__(self, fault, db):
        super().__init__(fault, db)
        self.msg, _ = _signal(fault)
        self.crc_name, _ = e2e_signal_names(self.msg)
        self.stuck = _stuck_raw(fault) if fault.kind == "stuck_at" else None

    def begin(self):
        if self.fault.kind == "freeze_value":
            self.stuck = None

    def frame(self, m, now_s):
        try:
            raw = self.msg.decode(bytes(m.data), decode_choices=False, scaling=False)
        except Exception:       # noqa: BLE001 - not a frame of this layout (an earlier wrong_dlc): as is
            return m
        sig = self.fault.signal
        if self.stuck is None:
            self.stuck = raw[sig]
        raw[sig] = self.stuck
        data = bytearray(self.msg.encode(raw, scaling=False, padding=False, strict=False))
        if self.crc_name is not None:
            data[0] = frame_crc(m.arbitration_id, bytes(data))
        return _copy(m, data)


class _Hold(_Stage):
    """delay and jitter: a FIFO of (due time, time held, frame) per fault (one id)."""
    holds = True

    def __init__(self, fault, db):
        super().__init__(fault, db)
        self.queue: deque[tuple[float, float, can.Message]] = deque()
        self.last_due = -math.inf
        self.rng = random.Random(fault.seed) if fault.kind == "jitter" else None

    @property
    def pending(self):
        return bool(self.queue)

    def process(self, frames, call):
        now, fid, q = call.now_s, self.frame_id, self.queue
        out = []
        if fid in call.ids:
            rest = []
            for m in frames:
                if m.arbitration_id != fid:
                    rest.append(m)
                    continue
                if self.on:
                    extra = self.fault.delay_s if self.rng is None else self.rng.uniform(0.0, self.fault.jitter_s)
                    due = max(now + extra, self.last_due)
                elif q:
                    due = max(now, self.last_due)       # after the fault: behind the backlog
                else:
                    rest.append(m)
                    continue
                self.last_due = due
                q.append((due, now, m))
                if due > now + _EPS:
                    self.delayed += 1
                    self._hit(now)
            frames = rest
        if q and call.from_sender_of(fid):
            while q and q[0][0] <= now + _EPS:
                _, held_at, m = q.popleft()
                out.append(m if now - held_at <= _EPS else
                           _copy(m, m.data, dlc=m.dlc, timestamp=m.timestamp + (now - held_at)))
        return out + frames if out else frames


class _Flood(_Stage):
    def __init__(self, fault, db):
        super().__init__(fault, db)
        self.rate = fault.load_pct / 100.0 * FLOOD_FRAMES_PER_S_AT_100
        self.sent = 0
        self.dut_ids = {m.frame_id for m in db.messages if DUT_NODE in m.senders}

    def _carrier(self, call: _Call) -> bool:
        if self.frame_id is not None:
            return self.frame_id in call.ids
        return any(i not in self.dut_ids and i != self.fault.frame_id for i in call.ids)

    def process(self, frames, call):
        if not self.on or not self._carrier(call):
            return frames
        target = int(math.floor(self.rate * (call.now_s - self.fault.start_s) + 1e-6))
        n = target - self.sent
        if n <= 0:
            return frames
        ts = frames[0].timestamp if frames else call.now_s
        fid = self.fault.frame_id
        extra = [can.Message(arbitration_id=fid, is_extended_id=False, dlc=8, timestamp=ts,
                             data=(self.sent + k).to_bytes(8, "little")) for k in range(n)]
        self.sent = target
        self.added += n
        self._hit(call.now_s)
        return list(frames) + extra


_STAGES = {"drop": _Drop, "burst_loss": _BurstLoss, "freeze_counter": _FreezeCounter,
           "skip_counter": _SkipCounter, "bad_checksum": _BadChecksum, "wrong_dlc": _WrongDlc,
           "freeze_value": _SignalValue, "stuck_at": _SignalValue, "delay": _Hold, "jitter": _Hold,
           "unknown_id_flood": _Flood}


class FaultInjector:
    """Applies ``faults`` to the frames of every ``apply(frames, now_s)`` call, in order."""

    def __init__(self, faults: list[Fault]):
        db = load_database()
        self.faults = list(faults)
        for i, f in enumerate(self.faults):
            if not isinstance(f, Fault):
                raise FaultError(f"faults[{i}]: not a Fault: {f!r}")
        self._stages: list[_Stage] = [_STAGES[f.kind](f, db) for f in self.faults]
        self._holds = any(s.holds for s in self._stages)
        self._parent: dict[int, int] = {}       # ids seen in one call are one sender (union-find)
        self.events: FaultLog = FaultLog(self._stages)

    # totals over all faults (the attributes of the three-kind injector, kept)
    @property
    def frames_dropped(self) -> int:
        return sum(s.dropped for s in self._stages)

    @property
    def frames_altered(self) -> int:
        return sum(s.altered for s in self._stages)

    @property
    def frames_delayed(self) -> int:
        return sum(s.delayed for s in self._stages)

    @property
    def frames_added(self) -> int:
        return sum(s.added for s in self._stages)

    def _find(self, i: int) -> int:
        p = self._parent
        root = i
        while p[root] != root:
            root = p[root]
        while p[i] != root:
            p[i], i = root, p[i]
        return root

    def _learn(self, ids: set[int]) -> None:
        p = self._parent
        roots = set()
        for i in ids:
            if i not in p:
                p[i] = i
            roots.add(self._find(i))
        if len(roots) > 1:
            r0 = min(roots)
            for r in roots:
                p[r] = r0

    def apply(self, frames: list[can.Message], now_s: float) -> list[can.Message]:
        if not self._stages:
            return frames
        busy = False
        for st in self._stages:
            on = st.fault.active(now_s)
            if on != st.on:
                st.on = on
                f = st.fault
                self.events.append(FaultEvent(now_s, f.label, f.kind, "begin" if on else "end", f.signal))
                st.begin() if on else st.end()
            busy = busy or on or st.pending
        if not busy:
            return frames
        frames = list(frames)
        call = _Call(self, frames, now_s)
        if self._holds:
            self._learn(call.ids)
        for st in self._stages:
            if st.on or st.pending:
                frames = st.process(frames, call)
        return frames

    def summary(self) -> list[dict[str, Any]]:
        """Per fault, in order: what it is and what it did to the frames."""
        return _summary(self._stages)


