"""`amrctl record` (telemetry and events to JSON lines) and `amrctl plot` (paper-style figures from them, or
from an MCAP recording: mcap_read.py).

A recording is UTF-8 JSON lines, one object per line:
  {"key": "amr/R/config", "rx": UNIX_TIME, "payload": {build document}}     first, if the daemon replied
  {"key": "amr/R/state",  "rx": UNIX_TIME, "payload": {telemetry}}
  {"key": "amr/R/event",  "rx": UNIX_TIME, "payload": {event}}
  {"key": "amr/R/obstacles", ...}                                            the obstacle input stream
  {"key": "amrctl/record", "rx": ..., "payload": {"kind": "recording_ended", "reason": ...}}
                                                                             last, when a write failed
A payload that is not a JSON object is kept as {"key", "rx", "raw": TEXT, "error": WHY}.
Each line goes to the operating system as it is written and the file is synced once a second
(amrd.ctl.recfile), so a killed recorder loses nothing, a power cut at most the last second and a
partial last line, which `plot` skips. A failed write (a full disk) ends the recording: the torn line
is cut off, a `recording_ended` record is written if it still fits, and `record` exits 1 with one line.
"""
from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np

from amrd.ctl.link import EXIT_ERR, CtlError, Link
from amrd.ctl.recfile import RecordFile, describe_oserror, read_jsonl
from amrd.ctl.mcap_read import is_mcap, mcap_lines
from amrd.ctl.stream import sample_line
from amrd.ctl.telemetry import normalize
from amrd.build.config import ConfigError, load_build, parse_build
from amrd.sim import plots

END_KEY = "amrctl/record"  # the key of the recorder's own last record (recording_ended)


class Recorder:
    """JSON lines to a RecordFile; after the first failed write every later document is dropped (counted)."""

    def __init__(self, f: RecordFile):
        self.f = f
        self.lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.dropped = 0

    def write(self, key: str, doc: dict | None = None, raw: bytes | None = None) -> None:
        line = sample_line(key, raw) if raw is not None else {"key": key, "rx": time.time(), "payload": doc}
        text = json.dumps(line, separators=(",", ":"), default=str) + "\n"
        with self.lock:
            if self.f.error is not None:
                self.dropped += 1
                return
            start = self.f.written
            try:
                self.f.write(text.encode("utf-8"))
            except OSError:
                self._end(start)
                return
            name = key.rsplit("/", 1)[-1]
            self.counts[name] = self.counts.get(name, 0) + 1

    def _end(self, whole: int) -> None:
        """After a failed write: cut the torn line (the file ends at `whole` bytes), then the end record if
        it still fits (a full disk may refuse it too)."""
        self.dropped += 1
        self.f.truncate(whole)
        end = {"key": END_KEY, "rx": time.time(), "payload": {"kind": "recording_ended", "reason": self.f.error}}
        reason, self.f.error = self.f.error, None
        try:
            self.f.write((json.dumps(end, separators=(",", ":")) + "\n").encode("utf-8"))
        except OSError:
            self.f.truncate(whole)
        self.f.error = reason

    def on_sample(self, key: str, raw: bytes) -> None:
        self.write(key, raw=raw)


def run_record(link: Link, path: str, duration: float | None, err) -> int:
    try:
        f = RecordFile(path)
    except OSError as e:
        raise CtlError(f"record: cannot write {path}: {describe_oserror(e)}", EXIT_ERR) from None
    try:
        rec = Recorder(f)
        try:
            config = link.command("config")
        except CtlError as e:
            print(f"record: no daemon config ({e}); recording without it (plot will need --build)", file=err)
        else:
            rec.write(link.keys["config"], doc=config)
        for name in ("state", "event", "obstacles", "config"):
            link.subscribe(name, rec.on_sample)
        t_end = None if duration is None else time.monotonic() + duration
        try:
            while (t_end is None or time.monotonic() < t_end) and f.error is None:
                time.sleep(0.1 if t_end is None else max(0.0, min(0.1, t_end - time.monotonic())))
                f.sync()
        except KeyboardInterrupt:
            pass
        link.__exit__()  # stop the callbacks before the file closes
    finally:
        f.close()
    summary = ", ".join(f"{v} {k}" for k, v in sorted(rec.counts.items())) or "nothing"
    if f.error is not None:
        print(f"record: recording ended: cannot write {path}: {f.error}; kept {summary} (whole lines; "
              f"{rec.dropped} documents not written)", file=err)
        return EXIT_ERR
    print(f"recorded {summary} to {path}", file=err)
    return 0


def read_recording(path: str) -> list[dict]:
    """The parseable lines of a recording, JSON lines (a torn last line is skipped) or MCAP (mcap_read.mcap_lines)."""
    if is_mcap(path):
        return mcap_lines(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise CtlError(f"plot: cannot read {path}: {e.strerror}", EXIT_ERR) from None
    except UnicodeDecodeError as e:
        raise CtlError(f"plot: {path} is not a recording (not UTF-8 text at byte {e.start}, not MCAP): give a file "
                       f"written by amrctl record (JSON lines or --format mcap)", EXIT_ERR) from None
    docs, _ = read_jsonl(text)
    return [d for d in docs if isinstance(d.get("key"), str)]


def _kind(rec: dict) -> str:
    return rec["key"].rsplit("/", 1)[-1]


def build_doc(records: list[dict]) -> dict | None:
    """The daemon's build document from the first config record."""
    for r in records:
        p = r.get("payload")
        if _kind(r) == "config" and isinstance(p, dict):
            if isinstance(p.get("build"), dict):
                return p["build"]
            return p
    return None


def to_series(records: list[dict], n: int, n_w: int) -> dict:
    """Telemetry records -> the series dict of amrd.sim.plots (missing values as NaN / grounded / mode 0)."""
    states, obstacles = [], []
    last_obs = None
    for r in sorted(records, key=lambda r: r.get("rx", 0.0)):
        p = r.get("payload")
        if not isinstance(p, dict):
            continue
        if _kind(r) == "obstacles":
            o = p.get("obstacles")
            last_obs = [x["p"] for x in o if isinstance(x, dict) and _ok(x.get("p"), 2)] if isinstance(o, list) else None
        elif _kind(r) == "state":
            s = normalize(p)
            if s["t"] is None:
                s["t"] = r.get("rx")
            if not isinstance(s["t"], (int, float)):
                continue
            states.append(s)
            obstacles.append(s["obstacles"] if s["obstacles"] is not None else last_obs)
    if not states:
        raise CtlError("plot: the recording has no telemetry (amr/R/state) samples", EXIT_ERR)
    order = np.argsort([s["t"] for s in states], kind="stable")
    states = [states[i] for i in order]
    obstacles = [obstacles[i] for i in order]
    nan = float("nan")

    def col(name, width, fill=nan):
        return np.array([s[name] if s[name] is not None and len(s[name]) == width else [fill] * width
                         for s in states], dtype=float)

    def rates(name, width):  # the commanded input u when the telemetry has it, else the measured rates
        return np.where(np.isnan(col("u_" + name, width)), col(name, width), col("u_" + name, width))

    def scal(name):
        return np.array([nan if s[name] is None else s[name] for s in states], dtype=float)

    t = np.array([s["t"] for s in states], dtype=float)
    u = np.hstack((rates("phi_dot", n), rates("rho_dot", n_w))) if n_w else rates("phi_dot", n)
    series = {
        "t": t - t[0],
        "w": col("w", 3),
        "w_d": col("w_d", 3),
        "phi": np.nan_to_num(col("phi", n, 0.0)),
        "u": u,
        "lifted": np.array([s["lifted"] if s["lifted"] is not None and len(s["lifted"]) == n else [False] * n
                            for s in states], dtype=bool),
        "mode": np.array([s["mode"] if s["mode"] is not None else 0 for s in states], dtype=int),
        "s": scal("s"),
        "V": scal("V"),
        "d_min": scal("d_min"),
        "state": np.array([str(s.get("state") or "") for s in states]),
    }
    labels = {}
    for s_ in states:
        if isinstance(s_.get("mode"), int) and isinstance(s_.get("mode_label"), str):
            labels[s_["mode"]] = s_["mode_label"]
    if labels:
        series["mode_labels"] = [labels.get(i, str(i)) for i in range(max(labels) + 1)]
    if any(o for o in obstacles):
        series["obstacles"] = [np.asarray(o if o else np.zeros((0, 2)), dtype=float).reshape(-1, 2) for o in obstacles]
    return series


def _ok(v, width) -> bool:
    return isinstance(v, list) and len(v) == width and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)


def run_plot(path: str, outdir: str, build_arg: str | None, out) -> int:

    out_path = Path(outdir)
    if out_path.exists() and not out_path.is_dir():
        raise CtlError(f"plot: --out {outdir} exists and is not a folder: give a folder (it is created if missing)",
                       EXIT_ERR)
    records = read_recording(path)
    try:
        if build_arg:
            build = load_build(build_arg)
        else:
            doc = build_doc(records)
            if doc is None:
                raise CtlError(f"plot: {path} has no config record; give the build with --build NAME|FILE", EXIT_ERR)
            build = parse_build(doc, source=f"{path} (config record)")
    except ConfigError as e:
        raise CtlError(f"plot: {e}", EXIT_ERR) from None
    series = to_series(records, build.n, build.n_w)
    if not np.isfinite(series["w"]).all(axis=1).any():
        raise CtlError("plot: no telemetry sample carries a head pose w", EXIT_ERR)
    try:
        paths = plots.paper_figures(build, series, outdir, title=f"{build.name}: recording {Path(path).name}")
    except OSError as e:
        raise CtlError(f"plot: cannot write into --out {outdir}: {e.strerror}", EXIT_ERR) from None
    for p in paths:
        print(f"wrote {p}", file=out)
    return 0
