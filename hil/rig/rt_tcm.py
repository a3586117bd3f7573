"""The TCM of a real-time run: our TCM or the user's command as a child process
(:class:`_TcmChild`), whether the plant hears it, and its silences."""
from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from hil.rig.rt_options import RealtimeError
from hil.rig.rt_stats import silence_episodes, stalls_explaining
from hil.rig.runner import TICK_S
from plant.node import PlantNode


class _TcmChild:
    """Our TCM (`python -m hil tcm`) or an external command, as a child process."""

    def __init__(self, argv: Sequence[str], cfg: dict[str, Any], stats_path: str | None, cpu: int | None,
                 label: str) -> None:
        env = dict(os.environ)
        env["CAN_INTERFACE"] = str(cfg["interface"])
        env["CAN_CHANNEL"] = str(cfg["channel"])
        if cfg.get("bitrate"):
            env["CAN_BITRATE"] = str(cfg["bitrate"])
        if cpu is not None:
            env["DCT_HIL_TCM_CPU"] = str(cpu)
        env.pop("DCT_HIL_PLANT_CPU", None)
        self.label = label
        self.stats_path = stats_path
        self.argv = list(argv)
        try:
            self.proc = subprocess.Popen(self.argv, env=env, stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError as e:
            raise RealtimeError(f"cannot start the TCM {shlex.join(self.argv)}: {e}") from None
        self.rc: int | None = None

    def poll(self) -> int | None:
        if self.rc is None:
            self.rc = self.proc.poll()
        return self.rc

    def _signal_group(self, sig: int) -> bool:
        """Send ``sig`` to the child's process group; False when no process of it is left."""
        try:
            os.killpg(self.proc.pid, sig)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    def _group_alive(self) -> bool:
        """Whether a process of the child's group is left that has not exited. An orphaned member
        that exited stays a zombie until init reaps it, and a zombie still answers signal 0: on
        this machine PID 1 reaps them ~1.5 s late, and stop() waited for that. A zombie holds no
        file (its stdout is closed), so it counts as gone; without /proc, any answer counts."""
        if not self._signal_group(0):
            return False
        try:
            entries = os.listdir("/proc")
        except OSError:
            return True
        pgid = self.proc.pid
        for name in entries:
            if not name.isdigit():
                continue
            try:
                with open(f"/proc/{name}/stat", encoding="ascii", errors="replace") as f:
                    fields = f.read().rsplit(")", 1)[1].split()     # after "pid (comm)"
            except (OSError, IndexError):
                continue
            if len(fields) > 2 and fields[2] == str(pgid) and fields[0] != "Z":
                return True
        return False

    def stop(self, timeout_s: float = 20.0, group_grace_s: float = 2.0) -> int | None:
        """SIGTERM to the child's whole process group, SIGKILL after ``timeout_s``; then whatever
        of the group outlived the child (a TCM under a wrapper shell) gets ``group_grace_s`` and
        SIGKILL. Every SIGTERM goes with a SIGCONT: a member held by SIGSTOP (a firmware stalled
        on purpose, a debugger) acts on it only once resumed. Left behind, such a member kept the
        rig's inherited stdout open, so a caller reading it until EOF waited for ever."""
        if self.poll() is None:
            for sig, wait in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 5.0)):
                self._signal_group(sig)
                if sig == signal.SIGTERM:
                    self._signal_group(signal.SIGCONT)
                try:
                    self.rc = self.proc.wait(wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
        if self._signal_group(signal.SIGTERM):      # members left: the leader is gone already
            self._signal_group(signal.SIGCONT)
            end = time.monotonic() + group_grace_s
            while time.monotonic() < end and self._group_alive():
                time.sleep(0.02)
            self._signal_group(signal.SIGKILL)
        return self.rc

    def stats(self) -> dict[str, Any] | None:
        if not self.stats_path:
            return None
        try:
            return json.loads(Path(self.stats_path).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None


def tcm_command(cfg: dict[str, Any], stats_path: str, tcm_sets: Sequence[str] = (), lead_s: float | None = None,
                virtual_time: bool = False) -> list[str]:
    """Our TCM as a child process (``dct-hil tcm``, in virtual time with ``virtual_time``)."""
    argv = [sys.executable, "-m", "hil", "tcm", *(["--virtual-time"] if virtual_time else []),
            "--interface", str(cfg["interface"]), "--channel", str(cfg["channel"]), "--stats-out", stats_path,
            "--status-interval", "0"]
    if cfg.get("bitrate"):
        argv += ["--bitrate", str(cfg["bitrate"])]
    if cfg.get("allow_network"):
        argv.append("--allow-network")
    if lead_s is not None:
        argv += ["--lead-ms", str(lead_s * 1e3)]
    for s in tcm_sets:
        argv += ["--set", s]
    return argv


def _tcm_status(plant: PlantNode, now: float) -> tuple[bool, bool]:
    """(a TCM is commanding the actuators, its TCM_Status says it is not in limp-home)."""
    heard = not plant.commands_lost
    st = plant.receiver.value("TCM_Status", now)
    return heard, heard and st is not None and int(st.get("LimpHome", 0)) == 0


def tcm_silences(arrivals: dict[int, list[float]], cycle_by_id: dict[int, tuple[float, str, str]],
                 desched: list[dict[str, Any]], faults=()) -> list[dict[str, Any]]:
    """Where the TCM's periodic frames stopped on the bus for more than SILENCE_CYCLES cycles
    (``hil.rig.rt_stats.merge_silences`` episodes over its messages), each with its ``cause``:
    ``injected fault`` (a fault of the scenario on one of those messages was active),
    ``rig descheduled`` / ``tcm descheduled`` (the machine held that node off the CPU then, for
    at least half the silence: the tick logs' episodes) or ``tcm`` (none of these: the TCM under
    test went quiet on its own)."""
    tcm_arrivals = {}
    for fid, ts in arrivals.items():
        cyc, name, sender = cycle_by_id[fid]
        if sender == "TCM" and cyc:
            tcm_arrivals[name] = (ts, cyc)
    eps = silence_episodes(tcm_arrivals)
    stalls = [(d["t_s"], d["desched_ms"], d["node"]) for d in desched]
    for ep in eps:
        lo, hi = ep["t_s"], ep["t_s"] + ep["gap_ms"] * 1e-3
        hit = [f for f in faults if (f.message is None or f.message in ep["messages"])
               and f.start_s < hi and f.end_s > lo]
        held = stalls_explaining(ep, stalls, TICK_S)
        if hit:
            ep["cause"] = "injected fault"
        elif held:
            ep["cause"] = "tcm descheduled" if all(who == "tcm" for who in held) else "rig descheduled"
        else:
            ep["cause"] = "tcm"
    return eps
