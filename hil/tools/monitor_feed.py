"""An in-process feed for ``dct-hil monitor`` (hidden ``--feed-scenario``): a scenario closed loop on a
python-can ``virtual`` channel, paced by the wall clock, in a thread of the monitor's own process.

python-can's virtual bus only reaches bus instances of the same process, so a monitor in one
process cannot see a plant in another one on ``virtual``; this feeder puts the plant and our TCM
(the lockstep runner's tick: plant, then TCM, every 10 ms, faults of the scenario injected at the
bus boundary) on the monitor's channel instead. ``profile="ford"`` runs the plant in the Ford
CGEA 1.2 profile with no TCM (ours does not speak that bus): engine, brake and HIL I/O frames only.

The feed can be paused (:meth:`Feeder.toggle`, key ``f`` in the monitor): the simulated time stops
and no frame is sent, so every message the monitor watches times out.
"""
from __future__ import annotations

import threading
import time

import can

from plant.node import PlantNode

from hil.rig.injector import FaultInjector
from hil.rig.runner import drain
from hil.rig.scenario import Scenario

TICK_S = 0.01


class Feeder(threading.Thread):
    def __init__(self, scenario: Scenario, channel: str, *, profile: str = "dct", speed: float = 1.0,
                 duration_s: float | None = None) -> None:
        super().__init__(name="dct-hil-monitor-feed", daemon=True)
        if not speed > 0:
            raise ValueError("speed must be positive")
        self.scenario = scenario
        self.channel = channel
        self.profile = profile
        self.speed = speed
        self.duration_s = duration_s
        self._stop_evt = threading.Event()
        self._paused = threading.Event()
        self._ready = threading.Event()
        self.sim_t = 0.0
        self.frames_sent = 0
        self.state = "starting"
        self.error: str | None = None

    def start(self) -> None:
        """Start the feed and return once its plant and TCM are built (or failed): the plant's
        kernel loads there, which on a cold numba cache is seconds of compiling that the monitor's
        clock and ``--duration`` should not count."""
        super().start()
        self._ready.wait()

    # ---- control (any thread) ---------------------------------------------------------------
    def toggle(self) -> None:
        if self._paused.is_set():
            self._paused.clear()
        else:
            self._paused.set()

    @property
    def paused(self) -> bool:
        return self._paused.is_set()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop_evt.set()
        if self.is_alive():
            self.join(timeout)

    def describe(self) -> str:
        st = "paused (f resumes)" if self.paused and self.state == "running" else self.state
        if self.state == "running" and not self.paused:
            st += " (f pauses)"
        text = f"feed {self.scenario.name} [{self.profile}] t={self.sim_t:.1f} s {st}"
        return text + (f": {self.error}" if self.error else "")

    # ---- the loop ---------------------------------------------------------------------------
    def run(self) -> None:
        buses = []
        try:
            kw = dict(interface="virtual", channel=self.channel, receive_own_messages=False,
                      preserve_timestamps=False)
            plant = PlantNode(None, self.scenario, ambient_c=self.scenario.ambient_c, profile=self.profile)
            plant_bus = can.Bus(**kw)
            buses.append(plant_bus)
            tcm = tcm_bus = None
            if self.profile == "dct":
                from tcm.node import TcmNode
                tcm = TcmNode()
                tcm_bus = can.Bus(**kw)
                buses.append(tcm_bus)
            injector = FaultInjector(self.scenario.faults)
            self.state = "running"
            self._ready.set()
            k = 0
            base = time.monotonic()
            t_wall0 = time.monotonic()
            while not self._stop_evt.is_set():
                if self.duration_s is not None and time.monotonic() - t_wall0 >= self.duration_s:
                    self.state = "stopped (--feed-duration)"
                    break
                now = k * TICK_S
                if now > self.scenario.duration_s:
                    self.state = "ended"
                    break
                if self._paused.is_set():
                    time.sleep(0.02)
                    base = time.monotonic() - now / self.speed     # resume where it stopped
                    continue
                wait = base + now / self.speed - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                for m in injector.apply(plant.step(now, drain(plant_bus)), now):
                    plant_bus.send(m)
                    self.frames_sent += 1
                if tcm is not None:
                    for m in injector.apply(tcm.step(now, drain(tcm_bus)), now):
                        tcm_bus.send(m)
                        self.frames_sent += 1
                self.sim_t = now
                k += 1
        except Exception as e:  # noqa: BLE001 - shown in the monitor's header
            self.state = "failed"
            self.error = f"{type(e).__name__}: {e}"
        finally:
            self._ready.set()
            for b in buses:
                b.shutdown()
