"""A desired head path from a CSV file -> the `trajectory` command document (docs/zenoh-api.md).

Columns, named by an optional header line (else by their count):
  t, x, y, theta   timed samples [s, m, m, rad]          -> {"type": "path", "points": [[t, x, y, theta], ...]}
  x, y             waypoints [m], travelled at `speed`   -> {"type": "waypoints", "points": [[x, y], ...], "speed": v}
  x, y, theta      waypoints with a heading (header needed: three bare columns are ambiguous)
Blank lines and lines starting with '#' are skipped. The document is checked as the daemon checks it
(`amrd.payloads.validate_command`: times strictly increasing, no jump between samples, speed within
limits.wheel_rate * r_w); every error is one line naming the file and the line.
"""
from __future__ import annotations

import csv
import io
import re
from pathlib import Path

from amrd.build.schema import MAX_FILE_BYTES, ConfigError
from amrd.payloads import CommandLimits, PayloadError, validate_command

HEADERS = {("t", "x", "y", "theta"): "path", ("x", "y"): "waypoints", ("x", "y", "theta"): "waypoints"}


def parse_trajectory_csv(text: str, source: str = "<csv>", speed: float | None = None, frame: str = "world",
                         speed_max: float | None = None, speed_from: str = "--path-speed V") -> dict:
    """The trajectory document of CSV text; ConfigError (one line per problem) naming `source` and the line.
    speed: the waypoints' speed [m/s] (required for waypoints); speed_max: the build's limit (None: none);
    speed_from: where the caller's user gives the speed (named in the error when it is missing)."""
    rows, lines, header = [], [], None
    for lineno, rec in _records(text):
        cells = [c.strip() for c in rec]
        if header is None and not rows and cells and not _is_number(cells[0]):
            header = tuple(c.lower() for c in cells)
            if header not in HEADERS:
                raise ConfigError([(f"line {lineno}", f"header {','.join(cells)!r}; expected one of "
                                    + "; ".join(",".join(h) for h in HEADERS))], source)
            continue
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            raise ConfigError([(f"line {lineno}", f"{','.join(cells)[:60]!r} is not a row of numbers")], source) from None
        rows.append(vals)
        lines.append(lineno)
    if not rows:
        raise ConfigError([("", "no rows of numbers; expected t,x,y,theta samples or x,y waypoints")], source)
    width = len(rows[0])
    if header is None:
        if width == 3:
            raise ConfigError([(f"line {lines[0]}", "three columns without a header: add 't,x,y,theta' samples "
                                "or a header 'x,y,theta' for waypoints")], source)
        if width not in (2, 4):
            raise ConfigError([(f"line {lines[0]}", f"{width} columns; expected 4 (t,x,y,theta) or 2 (x,y)")], source)
        header = ("t", "x", "y", "theta") if width == 4 else ("x", "y")
    for r, ln in zip(rows, lines):
        if len(r) != len(header):
            raise ConfigError([(f"line {ln}", f"{len(r)} columns; expected {len(header)} ({','.join(header)})")], source)
    kind = HEADERS[header]
    doc: dict = {"type": kind, "points": rows, "frame": frame}
    if kind == "waypoints":
        if speed is None:
            raise ConfigError([("", f"waypoints need a speed [m/s]: give {speed_from}")],
                              source)
        doc["speed"] = float(speed)
    return check_document(doc, source, speed_max, lines)


def check_document(doc: dict, source: str, speed_max: float | None, lines: list[int] | None = None) -> dict:
    """The daemon's validation of a trajectory document, its errors as a ConfigError naming the file line
    of a point (points[i] -> line L) when `lines` are known."""

    limits = CommandLimits(speed_max=float("inf") if speed_max is None else float(speed_max), radius_min=0.0)
    try:
        return validate_command("trajectory", doc, limits)
    except PayloadError as e:
        msg = str(e)
        if lines is not None:
            msg = re.sub(r"cmd/trajectory\.points\[(\d+)(?:\.\.(\d+))?\]",
                         lambda m: f"line {lines[int(m.group(1))]}" + (f"-{lines[int(m.group(2))]}" if m.group(2) else ""),
                         msg)
        raise ConfigError([("", msg.replace("cmd/trajectory.", "trajectory."))], source) from None


def load_trajectory_csv(path: str | Path, speed: float | None = None, frame: str = "world",
                        speed_max: float | None = None, speed_from: str = "--path-speed V") -> dict:
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ConfigError([("", f"cannot read trajectory file: {e.strerror or e}")], str(path)) from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError([("", f"larger than {MAX_FILE_BYTES} bytes")], str(path))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError([("", "not UTF-8 text")], str(path)) from None
    return parse_trajectory_csv(text, str(path), speed=speed, frame=frame, speed_max=speed_max, speed_from=speed_from)


def _records(text: str):
    """(line number, cells) of the non-blank, non-comment lines."""
    for i, line in enumerate(io.StringIO(text), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        yield i, next(csv.reader([s]))


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False
