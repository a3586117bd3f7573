"""``dct-hil monitor``: the model on hand-made frames, and the terminal UI driven in a pseudo terminal.

The pty tests run the monitor with its hidden in-process feed (``--feed-scenario``: the lockstep
plant + our TCM in a thread on the monitor's virtual channel, since python-can's virtual bus does
not cross processes), read the screen through a VT100 emulator (pyte) and type keys (pexpect).
"""
from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from dbc import Encoder, frame_crc
from hil.tools.monitor import BusMonitor, frame_bits, load_dbcs, render, sparkline

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------

def _feed_cycle(mon: BusMonitor, enc: Encoder, t0: float, n: int, **signals) -> float:
    t = t0
    for k in range(n):
        t = t0 + 0.01 * k
        mon.feed(enc.encode("ECM_EngineData", signals, t), t)
    return t


def test_decoded_values_age_rate_and_timeout():
    mon = BusMonitor()
    enc = Encoder()
    t = _feed_cycle(mon, enc, 0.0, 101, EngineSpeed=2450.0, AccelPedalPosition=30.0)
    st = mon.by_name["ECM_EngineData"]
    assert st.value_text("EngineSpeed") == "2450.00"
    assert st.value_text("AccelPedalPosition") == "30.0"
    assert st.status(t + 0.005) == "OK"
    assert st.age_s(t + 0.005) == pytest.approx(0.005)
    assert st.rate_hz(t) == pytest.approx(100, abs=1)
    assert st.counter_text() == "ok" and st.crc_text() == "ok"
    # the DBC cycle is 10 ms: timed out after more than 3 cycles without a frame
    assert st.status(t + 0.030) == "OK"
    assert st.status(t + 0.031) == "TIMEOUT"
    assert st.timeouts == 1
    assert mon.by_name["ECM_EngineTemp"].status(t) == "NO DATA"
    # load: 101 frames of 8 bytes (111 bits each) over the last second at 500 kbit/s
    assert mon.bus_load(t) == pytest.approx(101 * frame_bits(8) / 500_000, rel=0.02)


def test_counter_and_crc_errors_are_counted_and_shown():
    mon = BusMonitor()
    enc = Encoder()
    good = [enc.encode("GSM_Lever", {"LeverPosition": 3}, 0.0) for _ in range(3)]
    mon.feed(good[0], 0.00)
    mon.feed(good[0], 0.01)                  # the same counter again: frozen
    mon.feed(good[2], 0.02)                  # counter 0 -> 2 after the repeat: a jump
    st = mon.by_name["GSM_Lever"]
    assert (st.counter_repeats, st.counter_jumps) == (1, 1)
    assert st.status(0.025) == "CNT ERR" and st.counter_text() == "rep 1 jmp 1"
    bad = bytearray(enc.encode("GSM_Lever", {"LeverPosition": 3}, 0.03).data)
    bad[0] ^= 0xFF
    assert frame_crc(0x140, bytes(bad)) != bad[0]
    mon.feed(can.Message(arbitration_id=0x140, is_extended_id=False, data=bytes(bad)), 0.03)
    assert st.crc_errors == 1 and st.status(0.035) == "CRC ERR" and st.crc_text() == "ERR 1"
    # errors show for a second, then the status is OK again while frames keep coming
    t = 1.2
    for _ in range(3):
        mon.feed(enc.encode("GSM_Lever", {"LeverPosition": 3}, t), t)
        t += 0.01
    assert st.status(t) == "OK"
    assert mon.errors() == {"crc": 1, "counter": 2, "bad": 0}


def test_unknown_ids_and_bad_frames_never_raise():
    mon = BusMonitor()
    mon.feed(can.Message(arbitration_id=0x7DF, data=bytes(8), is_extended_id=False), 0.0)
    mon.feed(can.Message(arbitration_id=0x18DAF110, data=bytes(3), is_extended_id=True), 0.0)
    mon.feed(can.Message(arbitration_id=0x100, data=bytes(3), is_extended_id=False), 0.0)   # short
    mon.feed(can.Message(arbitration_id=0x100, is_remote_frame=True, is_extended_id=False), 0.0)
    assert mon.unknown_frames == 2
    assert dict(mon.unknown_ids) == {"0x7DF": 1, "0x18DAF110": 1}
    assert mon.by_name["ECM_EngineData"].bad_frames == 1
    assert mon.by_name["ECM_EngineData"].status(0.0) == "BAD FRAME"
    assert mon.non_data_frames == 1
    text = _render_text(mon, 0.1)
    assert "Unknown ids: 2 frames" in text and "0x7DF:1" in text


def test_sparkline():
    assert sparkline([0, 1, 2, 3, 4, 5, 6, 7], 8, 0, 7) == "▁▂▃▄▅▆▇█"
    last5 = sparkline(range(100), 5)              # the last 5 values, scaled to their own range
    assert len(last5) == 5 and last5[0] == "▁" and last5[-1] == "█"
    assert sparkline([], 10) == ""


def _render_text(mon: BusMonitor, now: float, width: int = 160, height: int = 60) -> str:
    pytest.importorskip("rich", reason="the monitor's screen needs rich (extra 'monitor')")
    from rich.console import Console
    console = Console(file=io.StringIO(), width=width, height=height, color_system=None, force_terminal=False)
    console.print(render(mon, now, width, height, "test"))
    return console.file.getvalue()


def test_render_shows_gear_sparklines_and_every_message():
    from plant.node import DriverInputs, PlantNode
    from dbc.enums import Lever
    mon = BusMonitor()
    plant = PlantNode(driver=lambda t: DriverInputs(app=0.2, lever=Lever.D))
    enc = Encoder()
    for k in range(60):
        now = 0.01 * k
        for m in plant.step(now, []):
            mon.feed(m, now)
        mon.feed(enc.encode("TCM_Status", {"CurrentGear": 3, "TargetGear": 4, "ShiftPhase": 2}, now), now)
    text = _render_text(mon, 0.595)
    assert "Gear: Gear3" in text and "Target: Gear4" in text and "Phase: TorquePhase" in text
    assert re.search(r"EngineSpeed [▁▂▃▄▅▆▇█]+ \d+\.\d\d rpm", text), text
    for name in ("ECM_EngineData", "ABS_VehicleData", "HIL_ShaftSpeeds", "TCM_Status", "TCM_ClutchCmd"):
        assert name in text
    assert re.search(r"TCM_ClutchCmd .*NO DATA", text)      # no TCM on this bus
    assert re.search(r"ECM_EngineData +0x100 +(99|100|101) .* ok +ok +OK", text), text


def test_ford_dbc_decodes_the_ford_profile():
    pytest.importorskip("opendbc", reason="the Ford DBC comes with the optional opendbc package (extra 'ford')")
    from plant.node import DriverInputs, PlantNode
    from dbc.enums import Lever
    mon = BusMonitor(load_dbcs(["ford", "dct"]))
    plant = PlantNode(driver=lambda t: DriverInputs(app=0.25, lever=Lever.N), profile="ford")
    for k in range(50):
        now = 0.01 * k
        for m in plant.step(now, []):
            mon.feed(m, now)
    assert mon.unknown_frames == 0
    st = mon.by_name["EngVehicleSpThrottle_CG1"]
    assert st.status(0.495) == "OK" and st.crc_text() == "-" and st.counter_text() == "-"
    rpm = float(st.value_text("EngAout_N_Actl"))
    assert 700 < rpm < 7000
    # the Ford profile leaves the alive counters it cannot compute at 0: the monitor says so
    assert mon.by_name["BrakeSysFeatures"].status(0.495) == "CNT ERR"
    assert mon.by_name["BrakeSysFeatures"].crc_text() == "?"
    text = _render_text(mon, 0.495)
    assert "EngAout_N_Actl" in text and "HIL_ShaftSpeeds" in text


@pytest.mark.realtime
def test_without_a_terminal_it_prints_the_last_screen_and_exits_0():
    pytest.importorskip("rich", reason="the monitor's screen needs rich (extra 'monitor')")
    r = subprocess.run([sys.executable, "-m", "hil", "monitor", "--interface", "virtual", "--channel",
                        "pytest-monitor-pipe", "--feed-scenario", "case1", "--duration", "2.5"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, COLUMNS="160", LINES="50"))
    assert r.returncode == 0, r.stderr
    assert re.search(r"ECM_EngineData +0x100 +\d+ +\d+ ms +ok +ok +OK", r.stdout), r.stdout
    assert "\x1b[" not in r.stdout                      # plain text into a pipe


@pytest.mark.realtime
def test_a_cold_numba_cache_is_compiled_before_the_monitor_s_clock_starts(tmp_path):
    """With no numba cache the feed's plant compiles its kernel for seconds; that happens before
    the monitor's --duration starts counting (Feeder.start waits for it), so the 2.5 s still show
    the bus running, as on a warm cache."""
    pytest.importorskip("rich", reason="the monitor's screen needs rich (extra 'monitor')")
    r = subprocess.run([sys.executable, "-m", "hil", "monitor", "--interface", "virtual", "--channel",
                        "pytest-monitor-cold", "--feed-scenario", "case1", "--duration", "2.5"],
                       cwd=ROOT, capture_output=True, text=True, timeout=180,
                       env=dict(os.environ, COLUMNS="160", LINES="50", NUMBA_CACHE_DIR=str(tmp_path)))
    assert r.returncode == 0, r.stderr
    assert any(tmp_path.rglob("*.nbi")), "the run did not compile into the empty cache"
    assert re.search(r"ECM_EngineData +0x100 +\d+ +\d+ ms +ok +ok +OK", r.stdout), r.stdout
    fed = re.search(r"feed case1 \[dct\] t=(\d+\.\d) s", r.stdout)
    assert fed and float(fed.group(1)) >= 1.5, r.stdout          # ~2.5 s of feed shown, not 0


def test_bus_options_short_and_long_like_the_node_commands():
    """The README's `dct-hil monitor -i I -c C` parses, -b too, as for `dct-hil plant`/`tcm`."""
    from hil.cli import build_parser
    parser = build_parser()
    for argv in (["-i", "socketcan", "-c", "vcan0", "-b", "250000"],
                 ["--interface", "socketcan", "--channel", "vcan0", "--bitrate", "250000"]):
        mon = parser.parse_args(["monitor", *argv])
        plant = parser.parse_args(["plant", *argv])
        assert (mon.interface, mon.channel, mon.bitrate) == ("socketcan", "vcan0", 250000)
        assert (mon.interface, mon.channel, mon.bitrate) == (plant.interface, plant.channel, plant.bitrate)


def test_usage_errors_exit_2():
    from hil.cli import main
    assert main(["monitor", "--interface", "virtual", "--channel", "x", "--dbc", "/nonexistent.dbc"]) == 2
    assert main(["monitor", "--interface", "virtual", "--channel", "x", "--refresh", "0"]) == 2
    assert main(["monitor", "--interface", "socketcan", "--channel", "vcan0", "--feed-scenario", "case1"]) == 2


# --------------------------------------------------------------------------
# the terminal UI in a pseudo terminal
# --------------------------------------------------------------------------

COLS, ROWS = 170, 60


def _pty_tools():
    pexpect = pytest.importorskip("pexpect", reason="the pty tests need pexpect (test extra)")
    pyte = pytest.importorskip("pyte", reason="the pty tests need pyte (test extra) to read the screen")
    return pexpect, pyte


class Screen:
    """A monitor in a pty (under ``sh`` so that ``stty -a`` afterwards shows the terminal it left)."""

    def __init__(self, *args: str) -> None:
        global pexpect
        pexpect, pyte = _pty_tools()
        cmd = " ".join([_q(sys.executable), "-m", "hil", "monitor", *map(_q, args)])
        env = dict(os.environ, TERM="xterm-256color", COLUMNS=str(COLS), LINES=str(ROWS))
        env.pop("NO_COLOR", None)
        self.child = pexpect.spawn("/bin/sh", ["-c", f"{cmd}; echo EXIT=$?; stty -a"], cwd=str(ROOT), env=env,
                                   dimensions=(ROWS, COLS))
        self.screen = pyte.Screen(COLS, ROWS)
        self.stream = pyte.ByteStream(self.screen)
        self.raw = bytearray()

    @property
    def text(self) -> str:
        return "\n".join(line.rstrip() for line in self.screen.display)

    def wait_for(self, pred, timeout: float = 40.0) -> str:
        """Read until ``pred(screen text)`` holds on a settled screen (no output for 80 ms)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                data = self.child.read_nonblocking(1 << 16, timeout=0.08)
            except pexpect.TIMEOUT:
                if pred(self.text):
                    return self.text
                continue
            except pexpect.EOF:
                break
            self.raw.extend(data)
            self.stream.feed(data)
        raise AssertionError(f"screen never satisfied the condition; last screen:\n{self.text}")

    def finish(self, timeout: float = 20.0) -> str:
        self.child.expect(pexpect.EOF, timeout=timeout)
        rest = self.child.before or b""
        self.raw.extend(rest)
        self.child.close()
        return rest.decode("utf-8", "replace")

    def kill(self) -> None:
        if self.child.isalive():
            self.child.terminate(force=True)


def _q(s: str) -> str:
    import shlex
    return shlex.quote(s)


def _row(text: str, message: str) -> str:
    m = re.search(rf"^{message} .*$", text, re.MULTILINE)
    return m.group(0) if m else ""


def test_monitor_in_a_pty_against_the_running_plant():
    scr = Screen("--interface", "virtual", "--channel", "pytest-monitor-dct", "--feed-scenario", "case1",
                 "--feed-speed", "3", "--refresh", "8")
    try:
        # case1 at 3x real time: launch in 1st, the 1-2 upshift after ~4 s simulated. Any gear past
        # 1st while the feed still runs: 2nd alone lasts ~1.3 s of wall time, and on a loaded
        # machine the screen did not settle (80 ms without output) inside it once
        # (and the sparkline's row: under three test processes on two cores, CI once got a screen
        # with the table row and without that row)
        text = scr.wait_for(lambda s: re.search(r"Gear: Gear[2-6]\b", s) and "EngineSpeed" in s
                            and re.search(r"ECM_EngineData +0x100 .*OK", s)
                            and re.search(r"EngineSpeed [▁▂▃▄▅▆▇█]+ \d+\.\d+ rpm", s))
        rpm = float(re.search(r"EngineSpeed (\d+\.\d+) rpm", text).group(1))
        assert 800 <= rpm <= 7000, text
        kmh = float(re.search(r"VehicleSpeed (\d+\.\d+) km/h", text).group(1))
        assert 10 <= kmh <= 200, text
        assert re.search(r"Message +ID +Hz +Age +Counter +CRC +Status +Signals", text), text
        row = _row(text, "ECM_EngineData")
        assert re.search(r"0x100 +\d+ +\d+ ms +ok +ok +OK", row), row
        assert re.search(r"EngineSpeed [▁▂▃▄▅▆▇█]+ \d+\.\d+ rpm", text)        # the sparkline
        assert re.search(r"Bus load: +\d+\.\d %", text) and "Unknown ids: 0 frames" in text
        assert "Target: Gear" in text and "Phase: " in text
        # stopping the feed: every message times out
        scr.child.send("f")
        text = scr.wait_for(lambda s: all("TIMEOUT" in _row(s, m) for m in
                                          ("ECM_EngineData", "TCM_Status", "HIL_ShaftSpeeds", "ECM_EngineTemp")))
        assert "paused" in text
        scr.child.send("q")
        tail = scr.finish()
    finally:
        scr.kill()
    assert "EXIT=0" in tail, tail
    assert b"\x1b[?1049l" in scr.raw and b"\x1b[?25h" in scr.raw     # left the alternate screen, cursor shown
    stty = tail.split("EXIT=0", 1)[1]
    assert re.search(r"(?<!-)icanon", stty) and re.search(r"(?<!-)\becho\b", stty), stty   # cooked mode again


def test_monitor_in_a_pty_counts_unknown_ids_on_a_ford_bus():
    pytest.importorskip("opendbc", reason="the Ford profile needs the optional opendbc package (extra 'ford')")
    scr = Screen("--interface", "virtual", "--channel", "pytest-monitor-ford", "--feed-scenario", "case1",
                 "--feed-profile", "ford", "--refresh", "8")
    try:
        text = scr.wait_for(lambda s: re.search(r"Unknown ids: [1-9]\d* frames", s)
                            and re.search(r"HIL_ShaftSpeeds +0x0A0 .*OK", s) and "0x201:" in s)
        assert "ECM_EngineData" in text and "NO DATA" in _row(text, "ECM_EngineData")   # not on a Ford bus
        scr.child.send("q")
        tail = scr.finish()
    finally:
        scr.kill()
    assert "EXIT=0" in tail, tail


def test_doctests():
    import doctest
    import hil.tools.monitor
    assert doctest.testmod(hil.tools.monitor).failed == 0
