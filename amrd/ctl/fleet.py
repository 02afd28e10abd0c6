"""amrctl over every robot of a zenoh network (behind a router): `list` and `monitor --all`.

`list`: the robots alive (liveliness get amr/*/alive, each daemon holds amr/R/alive while it runs) and
each one's state from its amr/R/cmd/status (the queries sent together), one line per robot. `monitor --all`: one live line per robot from amr/*/state and amr/*/event, robots leaving
(liveliness token gone) marked so.
"""
from __future__ import annotations

import json
import threading
import time

from amrd import payloads

from amrd.ctl.link import EXIT_OK, EXIT_UNREACHABLE, Link
from amrd.ctl.telemetry import head_error, normalize


def _robot_of(key) -> str:
    parts = str(key).split("/")
    return parts[1] if len(parts) > 2 and parts[0] == "amr" else ""


def fleet_status(link: Link) -> dict[str, dict]:
    """{robot: {"alive": True, "status": the status result or None, "error": str}} of every robot alive (its
    liveliness token seen within the link's timeout)."""
    s, timeout = link.session, link.target.timeout
    out: dict[str, dict] = {}
    for rep in s.liveliness().get("amr/*/alive", timeout=timeout):
        if rep.ok is not None:
            r = _robot_of(rep.ok.key_expr)
            if r:
                out.setdefault(r, {"alive": True, "status": None, "error": ""})
    # one status query per robot, all sent before any reply is read (a wildcard query would reach a daemon as
    # a verb it does not address; each daemon answers its own amr/R/cmd/status)
    pending = [(r, s.get(f"amr/{r}/cmd/status", timeout=timeout)) for r in out]
    for r, replies in pending:
        row = out[r]
        for rep in replies:
            if rep.ok is None:
                row["error"] = rep.err.payload.to_bytes().decode("utf-8", "replace") or "zenoh error reply"
                continue
            try:
                doc = payloads.loads(rep.ok.payload.to_bytes(), f"status reply of {r}")
            except payloads.PayloadError as e:
                row["error"] = str(e)
                continue
            if doc.get("ok") is True and isinstance(doc.get("result"), dict):
                row["status"] = doc["result"]
            else:
                row["error"] = str(doc.get("error", "no result"))
    return dict(sorted(out.items()))


def status_line(robot: str, row: dict) -> str:
    st = row.get("status")
    if st is None:
        why = row.get("error") or "no status reply"
        return f"{robot:<12} {'alive':<8} ({why})"
    mode = f"mode {st.get('mode')}" + (f" ({st['mode_label']})" if st.get("mode_label") else "")
    age = st.get("pose_age_s")
    pose = "no pose" if st.get("pose_seq") is None else (f"pose age {age:.3f} s" if isinstance(age, (int, float))
                                                          else "pose")
    faults = ", ".join(map(str, st.get("faults") or [])) or "none"
    reason = st.get("stop_reason") or st.get("fault_reason") or ""
    c = st.get("counters") or {}
    routers = c.get("net_routers")
    net = "" if routers is None else f"  routers {routers} (lost {c.get('net_router_lost', 0)})"
    return (f"{robot:<12} {str(st.get('state', '?')):<8} {mode}  {pose}  faults {faults}  build {st.get('build', '?')}"
            + net + (f"  ({reason})" if reason else ""))


def run_list(link: Link, as_json: bool, out) -> int:
    rows = fleet_status(link)
    if as_json:
        print(json.dumps(rows, indent=2), file=out)
        return EXIT_OK
    if not rows:
        print(f"no robot alive at {link.target.where()} (no amr/*/alive token within {link.target.timeout:g} s)",
              file=out)
        return EXIT_UNREACHABLE
    for r, row in rows.items():
        print(status_line(r, row), file=out)
    return EXIT_OK


class AllView:
    """The latest telemetry and event of every robot; `render()` is a rich table, one row per robot."""

    def __init__(self, where: str):
        self.where = where
        self.lock = threading.Lock()
        self.rows: dict[str, dict] = {}

    def _row(self, r: str) -> dict:
        return self.rows.setdefault(r, {"state": None, "rx": None, "n": 0, "event": None, "alive": None})

    def on_state(self, key: str, raw: bytes) -> None:
        r = _robot_of(key)
        try:
            doc = normalize(payloads.loads(raw, key))
        except payloads.PayloadError:
            return
        with self.lock:
            row = self._row(r)
            row["state"], row["rx"] = doc, time.monotonic()
            row["n"] += 1

    def on_event(self, key: str, raw: bytes) -> None:
        r = _robot_of(key)
        try:
            doc = payloads.loads(raw, key)
        except payloads.PayloadError as e:
            doc = {"kind": "unreadable", "msg": str(e)}
        with self.lock:
            self._row(r)["event"] = doc

    def on_alive(self, robot: str, alive: bool) -> None:
        with self.lock:
            self._row(robot)["alive"] = alive

    def lines(self) -> list[tuple[str, ...]]:
        """(robot, state, t, mode, |e|, d_min, pose age, sample age, last event) per robot, as text."""
        now = time.monotonic()
        out = []
        with self.lock:
            items = sorted((r, dict(v)) for r, v in self.rows.items())
        for r, v in items:
            st, ev = v["state"], v["event"]
            gone = v["alive"] is False
            if st is None:
                cells = ("gone" if gone else "waiting", "—", "—", "—", "—", "—", "—")
            else:
                e = head_error(st["w"], st["w_d"])
                cells = ("gone" if gone else str(st["state"] or "?"), _f(st["t"], ".1f"),
                         f"{st['mode']}" + (f" {st['mode_label']}" if st["mode_label"] else ""), _f(e, ".4f"),
                         _f(st["d_min"], ".3f"), _f(st["pose_age_s"], ".3f"), f"{now - v['rx']:.1f}")
            last = "" if ev is None else f"{ev.get('kind', '?')}: {ev.get('msg', '')}"
            out.append((r,) + cells + (last[:60],))
        return out

    def render(self):
        from rich.table import Table

        t = Table(title=f"amr/* at {self.where}", title_justify="left")
        for c in ("robot", "state", "t [s]", "mode", "|e| [m]", "d_min [m]", "pose age [s]", "sample age [s]",
                  "last event"):
            t.add_column(c, no_wrap=True)
        rows = self.lines()
        if not rows:
            t.add_row("waiting for telemetry on amr/*/state ...", *[""] * 8)
        for row in rows:
            style = {"RUNNING": "green", "ESTOP": "red", "FAULT": "red", "gone": "dim"}.get(row[1], "yellow")
            t.add_row(*row, style=style)
        return t


def _f(x, fmt: str) -> str:
    return "—" if x is None else format(x, fmt)


def run_monitor_all(link: Link, duration: float | None, console, refresh_hz: float = 4.0) -> int:
    """One line per robot until `duration` seconds have passed (None: until Ctrl-C)."""
    import zenoh
    from rich.live import Live

    view = AllView(link.target.where())

    def on_sample(name):
        def cb(sample):
            getattr(view, f"on_{name}")(str(sample.key_expr), sample.payload.to_bytes())
        return cb

    s = link.session
    ents = [s.declare_subscriber("amr/*/state", on_sample("state")), s.declare_subscriber("amr/*/event", on_sample("event")),
            s.liveliness().declare_subscriber(
                "amr/*/alive", lambda smp: view.on_alive(_robot_of(smp.key_expr), smp.kind == zenoh.SampleKind.PUT),
                history=True)]
    t_end = None if duration is None else time.monotonic() + duration
    period = 1.0 / refresh_hz
    try:
        with Live(view.render(), console=console, refresh_per_second=refresh_hz, auto_refresh=False) as live:
            while t_end is None or time.monotonic() < t_end:
                time.sleep(max(0.0, period if t_end is None else min(period, t_end - time.monotonic())))
                live.update(view.render(), refresh=True)
    except KeyboardInterrupt:
        pass
    finally:
        for e in ents:
            try:
                e.undeclare()
            except Exception:
                pass
    return EXIT_OK
