"""`amrctl monitor`: the latest telemetry sample, updated in place (rich.live), and a tail of events."""
from __future__ import annotations

import math
import threading
import time
from collections import deque

from amrd import payloads

from amrd.ctl.faults import group_faults
from amrd.ctl.link import Link
from amrd.ctl.telemetry import head_error, normalize

EVENT_TAIL = 8


class View:
    """Thread-safe holder of the latest state and the event tail; `render()` builds the rich renderable."""

    def __init__(self, robot: str, where: str):
        self.robot, self.where = robot, where
        self.lock = threading.Lock()
        self.state: dict | None = None
        self.state_rx = 0.0
        self.n_state = 0
        self.bad = 0
        self.events: deque = deque(maxlen=EVENT_TAIL)

    def on_state(self, key: str, raw: bytes) -> None:
        try:
            doc = normalize(payloads.loads(raw, key))
        except payloads.PayloadError:
            with self.lock:
                self.bad += 1
            return
        with self.lock:
            self.state, self.state_rx = doc, time.monotonic()
            self.n_state += 1

    def on_event(self, key: str, raw: bytes) -> None:
        try:
            doc = payloads.loads(raw, key)
        except payloads.PayloadError as e:
            doc = {"kind": "unreadable", "msg": str(e)}
        with self.lock:
            self.events.append(doc)

    def render(self):
        from rich.console import Group
        from rich.panel import Panel
        from rich.table import Table
        from rich.text import Text

        with self.lock:
            st, rx, n, bad, events = self.state, self.state_rx, self.n_state, self.bad, list(self.events)
        title = f"amr/{self.robot} at {self.where}"
        if st is None:
            body = Text(f"waiting for telemetry on amr/{self.robot}/state ...", style="yellow")
        else:
            body = Table.grid(padding=(0, 2))
            body.add_column(style="bold cyan", no_wrap=True)
            body.add_column()
            age = time.monotonic() - rx
            state_style = {"RUNNING": "bold green", "ESTOP": "bold red", "FAULT": "bold red"}.get(st["state"],
                                                                                                "bold yellow")
            body.add_row("state", Text(f"{st['state'] or '?'}", style=state_style)
                         + Text(f"   t = {_f(st['t'], '.2f')} s   sample age {age:.2f} s   #{n}"
                                + (f"   pose age {st['pose_age_s']:.3f} s" if st["pose_age_s"] is not None else "")
                                + (f"   unreadable {bad}" if bad else ""))
                         + Text(f"   ({st['stop_reason']})" if st["stop_reason"] else "", style="yellow"))
            body.add_row("mode σ", _mode_text(st["mode"], st["lifted"], st["mode_label"]))
            body.add_row("w", _vec(st["w"]))
            body.add_row("w_d", _vec(st["w_d"]) + Text(f"   |e| = {_f(head_error(st['w'], st['w_d']), '.4f')} m"))
            body.add_row("φ", _vec(st["phi"]))
            body.add_row("φ̇", _vec(st["phi_dot"]))
            body.add_row("ρ̇", _vec(st["rho_dot"]))
            if st["u_phi_dot"] is not None:
                body.add_row("u: φ̇ | ρ̇", _vec(st["u_phi_dot"]) + Text("  |  ") + _vec(st["u_rho_dot"]))
            body.add_row("s / V / d_min", Text(f"{_f(st['s'], '.4g')}  /  {_f(st['V'], '.4g')}  /  "
                                                f"{_f(st['d_min'], '.4f')} m"))
            body.add_row("faults", Text("; ".join(group_faults(st["faults"])) or "none",
                                        style="red" if st["faults"] else "green"))
            body.add_row("tick", Text(timing_line(st["tick"])))
        ev = Table.grid(padding=(0, 2))
        ev.add_column(style="dim", no_wrap=True)
        ev.add_column(style="magenta", no_wrap=True)
        ev.add_column()
        for e in events:
            ev.add_row(_f(e.get("t"), ".2f"), str(e.get("kind", "?")), str(e.get("msg", "")))
        if not events:
            ev.add_row("", "", Text("no events yet", style="dim"))
        return Group(Panel(body, title=title, title_align="left"),
                     Panel(ev, title=f"events (last {EVENT_TAIL})", title_align="left"))


def _f(x, fmt: str) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _vec(v):
    from rich.text import Text

    return Text("—" if v is None else " ".join(_f(x, "+.3f") for x in v))


def _mode_text(mode, lifted, label=None):
    from rich.text import Text

    t = Text(f"{'—' if mode is None else mode}" + (f" ({label})" if label else "") + "   ")
    if lifted is None:
        return t + Text("lifted: —")
    axes = [i + 1 for i, x in enumerate(lifted) if x]
    t += Text("".join("▲" if x else "▁" for x in lifted), style="magenta")
    return t + Text(f"   lifted axes: {', '.join(map(str, axes)) or 'none'}")


def timing_line(tick: dict) -> str:
    """Timing statistics as is: scalars as `name value`, one level of nesting as `name a/b/c v1/v2/v3`."""
    parts = []
    for k, v in tick.items():
        if isinstance(v, dict):
            items = [(kk, vv) for kk, vv in v.items() if isinstance(vv, (int, float)) and not isinstance(vv, bool)]
            if items:
                parts.append(f"{k} {'/'.join(kk for kk, _ in items)} {'/'.join(figure(vv) for _, vv in items)}")
        elif isinstance(v, (int, float, str, bool)):
            parts.append(f"{k} {figure(v)}")
    return "   ".join(parts) or "—"


def figure(v) -> str:
    """A figure as people read it: whole numbers from 100 on (µs: 21420, not 2.142e+04), else 4 digits."""
    if isinstance(v, float):
        return f"{v:.0f}" if abs(v) >= 100 else format(v, ".4g")
    return str(v)


def run_monitor(link: Link, duration: float | None, console, refresh_hz: float = 10.0) -> int:
    """Show the view until `duration` seconds have passed (None: until Ctrl-C)."""
    from rich.live import Live

    view = View(link.target.robot, link.target.where())
    link.subscribe("state", view.on_state)
    link.subscribe("event", view.on_event)
    t_end = None if duration is None else time.monotonic() + duration
    period = 1.0 / refresh_hz
    try:
        with Live(view.render(), console=console, refresh_per_second=refresh_hz, auto_refresh=False) as live:
            while t_end is None or time.monotonic() < t_end:
                remaining = period if t_end is None else min(period, t_end - time.monotonic())
                time.sleep(max(0.0, remaining))
                live.update(view.render(), refresh=True)
    except KeyboardInterrupt:
        pass
    return 0
