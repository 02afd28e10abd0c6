"""The daemon's log lines: what reaches `journalctl -u amrd` (or stderr outside systemd).

    from amrd.runtime import journal
    journal.configure("info")                   # once, in the shell (amrd run)
    journal.log_event(kind, msg, state, detail)  # the daemon's events, one line each, rate-limited

Every daemon event (the documents published on `amr/R/event`) is also a log line at a level chosen by
its kind (`event_level`): faults, e-stops and internal errors are errors; guard trips, refused commands,
bad input and CAN trouble are warnings; state changes and accepted commands are notices/info; mode
switches and rate-limit onsets are debug. Repeated lines of the same kind are rate-limited (a burst,
then one per interval, with the count of what was dropped) so a flood cannot fill the journal.

Under systemd (`$JOURNAL_STREAM` names our stderr) each line starts with the syslog priority
(`<3>` error, `<4>` warning, `<5>` notice, `<6>` info, `<7>` debug; sd-daemon(3)) so the journal keeps
the level and `journalctl -p warning` works; elsewhere a plain line with a UTC timestamp.
"""
from __future__ import annotations

import logging
import os
import sys
import time

LOGGER = "amrd"
NOTICE = 25  # between INFO and WARNING: syslog's 'notice' (state changes)
logging.addLevelName(NOTICE, "NOTICE")

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "notice": NOTICE, "warning": logging.WARNING,
          "error": logging.ERROR}

# syslog priorities (RFC 5424 severities) for the prefix that systemd-journald reads
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, NOTICE: 5, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}

_ERROR_KINDS = {"internal_error", "fault"}
_WARNING_KINDS = {"guard", "pose_rejected", "pose_stale", "bad_input", "selection_error", "selection_late",
                  "selection_fallback", "selection_worker", "realtime", "can_trace", "router_lost"}
_DEBUG_KINDS = {"mode_switch", "rate_limit", "plan"}


def event_level(kind: str, detail: dict | None = None) -> int:
    """The log level of a daemon event of this kind (see the module docstring)."""
    detail = detail or {}
    if kind == "state":
        to = detail.get("to")
        if to in ("FAULT", "ESTOP"):
            return logging.ERROR
        if to == "STOPPED":
            return logging.WARNING
        return NOTICE
    if kind == "command":
        return logging.INFO if detail.get("ok", True) else logging.WARNING
    if kind in _ERROR_KINDS:
        return logging.ERROR
    if kind in _DEBUG_KINDS:
        return logging.DEBUG
    if kind in _WARNING_KINDS or kind.startswith("can_") or kind.endswith("_error"):
        return logging.WARNING
    if kind.startswith("node") and kind.endswith("_state"):
        return logging.INFO
    return logging.INFO


class RateLimit(logging.Filter):
    """Per event kind: at most `burst` lines, then one per `interval_s`; the next line that passes says how
    many were dropped. Time from `clock` (monotonic by default) so tests can step it."""

    def __init__(self, burst: int = 10, interval_s: float = 10.0, clock=time.monotonic):
        super().__init__()
        self.burst, self.interval_s, self.clock = burst, interval_s, clock
        self._state: dict[str, list] = {}  # kind -> [window start, lines in window, dropped]

    def filter(self, record: logging.LogRecord) -> bool:
        kind = getattr(record, "kind", None) or record.getMessage()[:40]
        now = self.clock()
        st = self._state.get(kind)
        if st is None or now - st[0] >= self.interval_s:
            dropped = st[2] if st else 0
            self._state[kind] = [now, 1, 0]
            if dropped:
                record.msg = f"{record.msg} [{dropped} similar lines suppressed]"
            return True
        if st[1] < self.burst:
            st[1] += 1
            return True
        st[2] += 1
        return False


def under_journal(stream=None) -> bool:
    """True when `$JOURNAL_STREAM` (device:inode) names this stream's file: systemd connected it to the journal."""
    js = os.environ.get("JOURNAL_STREAM", "")
    if not js:
        return False
    stream = stream or sys.stderr
    try:
        dev, ino = (int(x) for x in js.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


class JournalFormatter(logging.Formatter):
    """`<P>message` for the journal (the journal adds its own time stamp and unit name)."""

    def format(self, record: logging.LogRecord) -> str:
        return f"<{_PRIORITY.get(record.levelno, 6)}>{record.getMessage()}"


class PlainFormatter(logging.Formatter):
    """`2026-12-15T13:02:49.123Z WARNING guard: ...` for a terminal or a file."""

    converter = time.gmtime

    def format(self, record: logging.LogRecord) -> str:
        t = time.strftime("%Y-%m-%dT%H:%M:%S", self.converter(record.created))
        return f"{t}.{int(record.msecs):03d}Z {record.levelname:<7s} {record.getMessage()}"


def configure(level: str = "info", stream=None, journal: bool | None = None, rate_limit: RateLimit | None = None
              ) -> logging.Logger:
    """Attach one handler to the `amrd` logger (replacing one configured before). `level` one of LEVELS;
    `journal` None = detect (`under_journal`)."""
    if level not in LEVELS:
        raise ValueError(f"log level {level!r}: expected one of {', '.join(LEVELS)}")
    stream = stream or sys.stderr
    log = logging.getLogger(LOGGER)
    for h in list(log.handlers):
        if getattr(h, "_amrd", False):
            log.removeHandler(h)
    h = logging.StreamHandler(stream)
    h._amrd = True  # type: ignore[attr-defined]
    use_journal = under_journal(stream) if journal is None else journal
    h.setFormatter(JournalFormatter() if use_journal else PlainFormatter())
    h.addFilter(rate_limit or RateLimit())
    log.addHandler(h)
    log.setLevel(LEVELS[level])
    log.propagate = False
    return log


def log_event(kind: str, msg: str, state: str = "", detail: dict | None = None) -> None:
    """One daemon event as one log line (`kind: msg`), at `event_level(kind, detail)`."""
    log = logging.getLogger(LOGGER)
    lvl = event_level(kind, detail)
    if log.isEnabledFor(lvl):
        log.log(lvl, "%s", f"{kind}: {msg}" + (f" [{state}]" if state and kind != "state" else ""),
                extra={"kind": f"{kind}:{(detail or {}).get('guard') or (detail or {}).get('to') or ''}"})
