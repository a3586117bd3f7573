"""The screen of ``dct-hil monitor`` (rich): the transmission panel, the sparklines, the bus
load and the message table of a :class:`hil.tools.monitor.BusMonitor` at one instant. Split out of
:mod:`hil.tools.monitor`, which keeps the bus state and the terminal application; it re-exports
:func:`render` and :func:`sparkline`."""
from __future__ import annotations

from typing import TYPE_CHECKING, Iterable

if TYPE_CHECKING:
    from hil.tools.monitor_state import BusMonitor

__all__ = ["render", "sparkline"]

_SPARK_CHARS = "▁▂▃▄▅▆▇█"

_STATUS_STYLE = {"OK": "bold green", "TIMEOUT": "bold white on red", "CRC ERR": "bold red",
                 "CNT ERR": "bold yellow", "BAD FRAME": "bold red", "NO DATA": "dim"}


def sparkline(values: Iterable[float], width: int, lo: float | None = None, hi: float | None = None) -> str:
    """The last ``width`` values as block characters (``lo``/``hi``: scale; default their range).

    >>> sparkline([0, 1, 2, 3, 4, 5, 6, 7], 8, 0, 7)
    '▁▂▃▄▅▆▇█'
    """
    vals = list(values)[-width:] if width > 0 else []
    if not vals:
        return ""
    lo = min(vals) if lo is None else lo
    hi = max(vals) if hi is None else hi
    span = hi - lo
    n = len(_SPARK_CHARS) - 1
    out = []
    for v in vals:
        k = 0 if span <= 0 else int(round((min(max(v, lo), hi) - lo) / span * n))
        out.append(_SPARK_CHARS[k])
    return "".join(out)


def _age_text(age: float | None) -> str:
    if age is None:
        return "-"
    if age < 1.0:
        return f"{age * 1000:.0f} ms"
    if age < 100:
        return f"{age:.1f} s"
    return f"{age:.0f} s"


def render(mon: BusMonitor, now: float, width: int = 160, height: int = 50, title: str = "",
           footer: str = ""):
    """The screen: a rich renderable of ``mon`` at ``now`` for a ``width`` x ``height`` terminal."""
    from rich import box
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    parts = []
    head = Text()
    head.append(" dct-hil monitor ", style="bold reverse")
    head.append(f"  {title}" if title else "")
    head.append("   q quit", style="dim")
    if footer:
        head.append(f"   {footer}", style="cyan")
    parts.append(head)

    # transmission and bus
    top = Table.grid(padding=(0, 3))
    gear = Text()
    for label in ("gear", "target", "phase", "type", "lever", "mode"):
        if mon.gear_source(label) is None:
            continue
        value, st = mon.gear_text(label, now)
        gear.append(f"{label.capitalize()}: ", style="bold")
        style = "bold" if st == "OK" else ("dim" if st == "NO DATA" else "red")
        gear.append(value + ("" if st in ("OK", "NO DATA") else f" ({st})"), style=style)
        gear.append("  ")
    load = mon.bus_load(now)
    err = mon.errors()
    bus = Text()
    bus.append("Bus load: ", style="bold")
    bus.append(f"{100 * load:5.1f} %", style="red" if load > 0.8 else "")
    bus.append(f" of {mon.bitrate // 1000} kbit/s   ")
    bus.append("Frames: ", style="bold")
    bus.append(f"{mon.frame_rate(now):6.0f}/s ({mon.frames} total)   ")
    bus.append("Errors: ", style="bold")
    bus.append(f"CRC {err['crc']}  counter {err['counter']}  bad frame {err['bad']}",
               style="red" if any(err.values()) else "")
    unk = Text()
    unk.append("Unknown ids: ", style="bold")
    unk.append(f"{mon.unknown_frames} frames, {mon.unknown_rate(now):.0f}/s, {len(mon.unknown_ids)} ids")
    if mon.unknown_ids:
        most = mon.unknown_ids.most_common(max(1, (width - 50) // 13))
        unk.append("  " + " ".join(f"{k}:{v}" for k, v in most)
                   + (" ..." if len(mon.unknown_ids) > len(most) else ""))
    top.add_row(gear)
    top.add_row(bus)
    top.add_row(unk)
    parts.append(top)

    # sparklines
    spark_w = max(10, min(mon.spark_len, width - 40))
    sp = Table.grid(padding=(0, 1))
    for label in mon.spark_candidates:
        msg_name, sig = mon.spark_source(label)
        st = mon.by_name[msg_name]
        hist = mon.spark[(msg_name, sig)]
        cur = st.value_text(sig) if st.values else "-"
        unit = next((s.unit for s in st.signals if s.name == sig), "")
        lo = min(0.0, min(hist)) if hist else 0.0
        hi = max(hist) if hist else 1.0
        sp.add_row(Text(f"{sig:>17}", style="bold"), Text(sparkline(hist, spark_w, lo, hi or 1.0), style="cyan"),
                   Text(f"{cur} {unit}".strip() + (f"  (scale {round(lo)}..{round(hi)})" if hist else ""), style="bold"))
    if mon.spark_candidates:
        parts.append(sp)

    # messages: fixed column widths; the signals are packed into lines here (never split inside)
    states = sorted(mon.by_name.values(), key=lambda s: (s.last_t is None, s.frame_id))
    name_w = max([7] + [len(s.name) for s in states[:200]])
    id_w = 10 if any(s.extended for s in states) else 5
    cols = (("Message", name_w, "left"), ("ID", id_w, "left"), ("Hz", 4, "right"), ("Age", 7, "right"),
            ("Counter", 13, "left"), ("CRC", 6, "left"), ("Status", 9, "left"))
    # every column but the last costs a divider (1) and a space (1)
    sig_w = max(24, width - sum(w for _, w, _ in cols) - 2 * len(cols) - 1)
    table = Table(box=box.SIMPLE_HEAD, expand=False, pad_edge=False, show_edge=False, padding=(0, 1, 0, 0))
    for title_, w, justify in cols:
        table.add_column(title_, min_width=w, max_width=w, no_wrap=True, justify=justify, overflow="ellipsis",
                         style="bold" if title_ == "Message" else None)
    table.add_column("Signals", min_width=sig_w, max_width=sig_w, overflow="fold")
    # lines left for message rows: header 1, panel 3, sparklines, table head 2, trailer 1, spare 1
    budget = max(4, height - 1 - 3 - len(mon.spark_candidates) - 2 - 1 - 1)
    shown = 0
    for st in states:
        sig_text = Text()
        line_len = 0
        rows = 1
        for name, value, unit in st.signal_texts():
            entry = f"{value} {unit}" if unit and value != "-" else value
            n = len(name) + 1 + len(entry)
            if line_len and line_len + 2 + n > sig_w:
                sig_text.append("\n")
                rows += 1
                line_len = 0
            elif line_len:
                sig_text.append("  ")
                line_len += 2
            sig_text.append(name, style="dim")
            sig_text.append(" " + entry)
            line_len += n
        if rows > budget:
            break
        budget -= rows
        status = st.status(now)
        width_id = 8 if st.extended else 3
        table.add_row(st.name, f"0x{st.frame_id:0{width_id}X}", f"{st.rate_hz(now, mon.window_s(now)):.0f}",
                      _age_text(st.age_s(now)), st.counter_text(), st.crc_text(),
                      Text(status, style=_STATUS_STYLE.get(status, "")), sig_text)
        shown += 1
    parts.append(table)
    if shown < len(states):
        never = sum(1 for s in states[shown:] if s.last_t is None)
        parts.append(Text(f"... {len(states) - shown} more messages not shown ({never} never seen); "
                          "a taller terminal shows more", style="dim"))
    return Group(*parts)
