"""amrctl for scripts: samples as lines. `monitor --json` and the plain monitor when stdout is not a terminal,
`hz KEY` (the rate of a stream, as `ros2 topic hz`), `echo KEY [--field F]` (as `ros2 topic echo --field`).

Samples arrive on zenoh's threads and are queued; the main thread prints them, so a closed stdout ends
the command there (amrd.pipes). Every loop is bounded by --duration / --count or ends at Ctrl-C.
"""
from __future__ import annotations

import json
import math
import queue
import time

from amrd import payloads

from amrd.ctl import argtypes
from amrd.ctl.faults import group_faults
from amrd.ctl.link import EXIT_ERR, EXIT_OK, EXIT_USAGE, CtlError, Link
from amrd.ctl.telemetry import head_error, normalize

STREAMS = ("state", "event", "obstacles", "pose", "config")


def key_of(link: Link, name: str) -> str:
    """A stream name of the robot (state, event, obstacles, pose, config) or a key expression (with '/')."""
    if "/" in name:
        return name
    if name in STREAMS:
        return link.keys[name]
    raise CtlError(f"{name!r} is not a stream: give one of {', '.join(STREAMS)} or a key expression such as "
                   f"amr/{link.target.robot}/state", EXIT_USAGE)


def sample_line(key: str, raw: bytes, rx: float | None = None) -> dict:
    """One sample as a recording line: {"key", "rx", "payload"}, or {"key", "rx", "raw", "error"} when the
    payload is not a JSON object (the shape of `amrctl record`'s lines)."""
    line = {"key": key, "rx": time.time() if rx is None else rx}
    try:
        line["payload"] = payloads.loads(raw, key)
    except payloads.PayloadError as e:
        line["raw"] = raw.decode("utf-8", "replace")
        line["error"] = str(e)
    return line


class Pump:
    """Subscriptions whose samples (key, raw, monotonic rx) wait in a queue for the main thread."""

    def __init__(self, link: Link, exprs):
        self.q: queue.Queue = queue.Queue(maxsize=100_000)
        self.dropped = 0
        for e in exprs:
            link.subscribe_key(e, self._on)

    def _on(self, key: str, raw: bytes) -> None:
        try:
            self.q.put_nowait((key, raw, time.monotonic()))
        except queue.Full:
            self.dropped += 1

    def run(self, on_sample, duration: float | None, count: int | None = None, on_tick=None,
            tick_s: float = 0.1) -> int:
        """on_sample(key, raw, rx) for each sample until `duration` s, `count` samples or Ctrl-C;
        on_tick(now) every tick_s. -> the number of samples handled."""
        t_end = None if duration is None else time.monotonic() + duration
        n, next_tick = 0, time.monotonic() + tick_s
        try:
            while (t_end is None or time.monotonic() < t_end) and (count is None or n < count):
                now = time.monotonic()
                wait = min(next_tick, t_end if t_end is not None else next_tick) - now
                try:
                    key, raw, rx = self.q.get(timeout=max(0.0, wait))
                except queue.Empty:
                    pass
                else:
                    on_sample(key, raw, rx)
                    n += 1
                now = time.monotonic()
                if on_tick is not None and now >= next_tick:
                    on_tick(now)
                    next_tick = now + tick_s
        except KeyboardInterrupt:
            pass
        return n


def run_monitor_json(link: Link, exprs, duration: float | None, out) -> int:
    """`monitor --json`: every sample as one JSON line, in the shape of `amrctl record`'s lines."""
    pump = Pump(link, exprs)

    def emit(key, raw, rx):
        print(json.dumps(sample_line(key, raw), separators=(",", ":"), default=str), file=out, flush=True)

    pump.run(emit, duration)
    return EXIT_OK


def _fmt(x, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def state_line(robot: str, st: dict) -> str:
    """A telemetry sample (normalized) as one `name=value` line, for grep and awk."""
    lifted = ",".join(str(i + 1) for i, x in enumerate(st["lifted"] or []) if x) or "none"
    faults = "; ".join(group_faults(st["faults"])) or "none"
    return (f"robot={robot} t={_fmt(st['t'], '.2f')} state={st['state'] or '?'} mode={_fmt(st['mode'], 'd')} "
            f"lifted={lifted} e={_fmt(head_error(st['w'], st['w_d']), '.4f')} d_min={_fmt(st['d_min'], '.4f')} "
            f"pose_age={_fmt(st['pose_age_s'], '.3f')} faults={json.dumps(faults)}"
            + (f" stop_reason={json.dumps(st['stop_reason'])}" if st["stop_reason"] else ""))


def event_line(robot: str, doc: dict) -> str:
    return (f"robot={robot} t={_fmt(doc.get('t'), '.2f')} event={doc.get('kind', '?')} "
            f"msg={json.dumps(str(doc.get('msg', '')))}")


def run_monitor_lines(link: Link, exprs, duration: float | None, out, period_s: float = 0.1) -> int:
    """The monitor when stdout is not a terminal: each event as a line when it arrives, and each robot's latest
    telemetry as a line every `period_s` (when a new sample came), no width limit."""
    pump = Pump(link, exprs)
    latest: dict[str, dict] = {}

    def on_sample(key, raw, rx):
        robot = key.split("/")[1] if key.count("/") >= 2 else key
        try:
            doc = payloads.loads(raw, key)
        except payloads.PayloadError as e:
            print(f"robot={robot} unreadable={json.dumps(str(e))}", file=out, flush=True)
            return
        if key.endswith("/event"):
            print(event_line(robot, doc), file=out, flush=True)
        else:
            latest[robot] = normalize(doc)

    def on_tick(now):
        for robot in sorted(latest):
            print(state_line(robot, latest[robot]), file=out, flush=True)
        latest.clear()

    pump.run(on_sample, duration, on_tick=on_tick, tick_s=period_s)
    return EXIT_OK


def field_of(doc, path: str):
    """The value at a dotted path ('w.0', 'timing.lateness_us.p99'); KeyError when the document has none."""
    v = doc
    for part in path.split("."):
        if isinstance(v, dict) and part in v:
            v = v[part]
        elif isinstance(v, list) and part.lstrip("-").isdigit() and -len(v) <= int(part) < len(v):
            v = v[int(part)]
        else:
            raise KeyError(part)
    return v


def run_echo(link: Link, name: str, field: str | None, count: int | None, duration: float | None, out, err) -> int:
    """`echo KEY [--field F]`: each sample's payload (or its field F) as one JSON line; exit 1 when samples came
    and none had the field (the fields of the last one are named)."""
    key = key_of(link, name)
    pump = Pump(link, [key])
    seen = {"n": 0, "missing": 0, "last": None}

    def on_sample(k, raw, rx):
        seen["n"] += 1
        try:
            doc = payloads.loads(raw, k)
        except payloads.PayloadError as e:
            print(f"amrctl echo: {e}", file=err)
            return
        if field is None:
            print(json.dumps(doc, separators=(",", ":")), file=out, flush=True)
            return
        try:
            v = field_of(doc, field)
        except KeyError:
            seen["missing"] += 1
            seen["last"] = doc
            return
        print(v if isinstance(v, str) else json.dumps(v, separators=(",", ":")), file=out, flush=True)

    pump.run(on_sample, duration, count=count)
    if field is not None and seen["n"] and seen["missing"] == seen["n"]:
        fields = ", ".join(seen["last"]) if isinstance(seen["last"], dict) else "none"
        raise CtlError(f"echo: no sample on {key} has the field {field!r} (its fields: {fields})", EXIT_ERR)
    if field is not None and seen["missing"]:
        print(f"amrctl echo: {seen['missing']} of {seen['n']} samples had no field {field!r}", file=err)
    return EXIT_OK


def rate_stats(rx: list[float]) -> dict | None:
    """Receive times [s] -> {rate_hz, min_s, max_s, std_s, window} of the intervals (None below 2 samples)."""
    if len(rx) < 2:
        return None
    dt = [b - a for a, b in zip(rx, rx[1:])]
    mean = sum(dt) / len(dt)
    std = math.sqrt(sum((d - mean) ** 2 for d in dt) / len(dt))
    return {"rate_hz": 1.0 / mean if mean > 0 else math.inf, "min_s": min(dt), "max_s": max(dt), "std_s": std,
            "window": len(rx)}


def run_hz(link: Link, name: str, window: int, duration: float | None, out, as_json: bool = False) -> int:
    """`hz KEY`: the receive rate of a stream over the last `window` samples, one line a second; exit 1 when
    nothing arrived."""
    key = key_of(link, name)
    pump = Pump(link, [key])
    rx: list[float] = []
    total = {"n": 0, "at_tick": 0}

    def on_sample(k, raw, t):
        rx.append(t)
        del rx[:-window]
        total["n"] += 1

    def on_tick(now):
        fresh, total["at_tick"] = total["n"] > total["at_tick"], total["n"]
        s = rate_stats(rx) if fresh else None
        if as_json:
            print(json.dumps({"key": key, **(s or {"rate_hz": None, "window": len(rx)})}), file=out, flush=True)
        elif s is None:
            print(f"{key}: no new messages" if not fresh else f"{key}: 1 message, no rate yet", file=out, flush=True)
        else:
            print(f"{key}: average rate {s['rate_hz']:.3f} Hz   min {s['min_s']:.4f} s  max {s['max_s']:.4f} s  "
                  f"std dev {s['std_s']:.5f} s  window {s['window']}", file=out, flush=True)

    pump.run(on_sample, duration, on_tick=on_tick, tick_s=1.0)
    if total["n"] == 0:
        raise CtlError(f"hz: no sample on {key}: is amrd running and publishing it at {link.target.where()}?",
                       EXIT_ERR)
    return EXIT_OK


def add_parsers(sub) -> None:
    """The `hz` and `echo` verbs."""
    streams = ", ".join(STREAMS)
    h = sub.add_parser("hz", help="receive rate of a stream (as ros2 topic hz), one line a second")
    h.add_argument("key", metavar="KEY", help=f"a stream of the robot ({streams}) or a key expression")
    h.add_argument("--window", type=argtypes.count, default=100, metavar="N", help="samples the rate is taken over "
                                                                           "(default 100)")
    h.add_argument("--duration", type=argtypes.positive, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    h.add_argument("--json", action="store_true", help="one JSON object a second: rate_hz, min_s, max_s, std_s, "
                                                       "window")
    e = sub.add_parser("echo", help="print a stream's samples, one JSON line each (as ros2 topic echo)")
    e.add_argument("key", metavar="KEY", help=f"a stream of the robot ({streams}) or a key expression")
    e.add_argument("--field", metavar="F", help="only this field, a dotted path: state, w.0, timing.lateness_us.p99")
    e.add_argument("--count", type=argtypes.count, metavar="N", help="stop after N samples")
    e.add_argument("--duration", type=argtypes.positive, metavar="S", help="stop after S seconds (default: until Ctrl-C)")


def run_stream_verb(a, link: Link, out, err) -> int:
    """hz, echo, and the monitor as lines (--json, or stdout not a terminal)."""
    if a.verb == "hz":
        return run_hz(link, a.key, a.window, a.duration, out, a.json)
    if a.verb == "echo":
        return run_echo(link, a.key, a.field, a.count, a.duration, out, err)
    exprs = ["amr/*/state", "amr/*/event"] if a.all else [link.keys["state"], link.keys["event"]]
    if a.json:
        return run_monitor_json(link, exprs, a.duration, out)
    return run_monitor_lines(link, exprs, a.duration, out, 0.25 if a.all else 0.1)
