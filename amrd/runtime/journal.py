"""The daemon's log lines: what reaches `journalctl -u amrd` (or stderr outside systemd).

    from amrd.runtime import journal
    journal.configure("info")                   # once, in the shell (amrd run)
    journal.log_event(kind, msg, state, detail)  # the daemon's events, one line each, rate-limited

Every daemon event (the documents published on `amr/R/event`) is also a log line at a level chosen by
its kind (`event_level`): faults, e-stops and internal errors are errors; guard trips, refused commands,
bad input and CAN trouble are warnings; state changes and accepted commands are notices/info; mode
switches and rate-limit onsets are debug. Repeated lines of the same kind are rate-limited (a burst,
then one per interval, with the count of what was dropped) so a flood cannot fill the journal.

Under systemd (`$JOURNAL_STREAM` names our stderr) each line is sent to journald over its native
protocol (a datagram of `FIELD=value` lines to /run/systemd/journal/socket; systemd's "Native Journal
Protocol") with structured fields beside MESSAGE and PRIORITY: AMRD_KIND (the event kind), AMRD_STATE
(the daemon state), and each scalar of the event's detail as AMRD_<KEY> (AMRD_NODE, AMRD_GUARD,
AMRD_JOINT, AMRD_TO, ...), so `journalctl -u amrd AMRD_KIND=guard` works. Where that socket cannot
be reached, the line goes to stderr starting with the syslog priority (`<3>` error, `<4>` warning,
`<5>` notice, `<6>` info, `<7>` debug; sd-daemon(3)) so the journal keeps the level; outside systemd
a plain line with a UTC timestamp and the level.

The lines suppressed by the rate limit are counted per kind and reported on a timer (every
interval, one warning per kind `journal: N 'kind' lines suppressed in the last S s`), not only with
the next line of the same kind.

`configure(..., threaded=True)` (amrd run, the HIL's runs) writes the event lines on a thread of their own
(`LineWriter`, "amrd-journal"): the thread that reports an event, the control loop's among them, only checks
the level and queues the line with its time (one queue store: a line's record, rate limit, formatting and
datagram cost the loop's tick 70-110 µs after 2 ms of sleep and 150-265 µs after 10 ms on this VM, 30-50 µs
warm, in two measurements; queued, 4 / 15 / 47 µs). The
lines keep their order and their time (the record's `created` is the report's); at most
LineWriter.MAX_PENDING lines wait, one more is dropped and counted, and the next line written says how many
(a warning). `unconfigure()` writes what is queued before it ends the thread; `drain()` waits until the queue
is written (amrd run's last line comes after the daemon's). Without the thread (the default: tests, tools)
`log_event` writes at once.
"""
from __future__ import annotations

import atexit
import logging
import os
import queue
import re
import socket
import stat
import struct
import sys
import threading
import time

LOGGER = "amrd"
JOURNAL_SOCKET = "/run/systemd/journal/socket"
IDENTIFIER = "amrd"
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
        self._lock = threading.Lock()  # the report timer's thread reads what the loggers' threads count

    def filter(self, record: logging.LogRecord) -> bool:
        with self._lock:
            return self._pass(record)

    def _pass(self, record: logging.LogRecord) -> bool:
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

    def flush(self, now: float | None = None) -> list[tuple[str, int, float]]:
        """(kind, lines dropped, seconds since its window opened) for every kind with dropped lines, their
        count then reset (the timer's report; the next line of the kind is not marked again)."""
        now = self.clock() if now is None else now
        out = []
        with self._lock:
            for kind, st in self._state.items():
                if st[2]:
                    out.append((kind, st[2], now - st[0]))
                    st[2] = 0
        return out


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


_FIELD_RE = re.compile(r"[^A-Z0-9_]")


def field_name(key: str) -> str:
    """A journal field name from a detail key: upper case, [A-Z0-9_], not starting with '_' or a digit."""
    name = _FIELD_RE.sub("_", str(key).upper()).lstrip("_")
    return ("X" + name if name[:1].isdigit() else name)[:64] or "X"


def encode_fields(fields: dict[str, str]) -> bytes:
    """One journal entry in the native protocol: `NAME=value\n` per field, or for a value holding a newline
    `NAME\n` + its length (64-bit little endian) + the value + `\n`."""
    out = []
    for k, v in fields.items():
        b = v.encode("utf-8", "replace") if isinstance(v, str) else bytes(v)
        name = k.encode("ascii")
        if b"\n" in b:
            out.append(name + b"\n" + struct.pack("<Q", len(b)) + b + b"\n")
        else:
            out.append(name + b"=" + b + b"\n")
    return b"".join(out)


def entry_fields(record: logging.LogRecord) -> dict[str, str]:
    """The journal fields of a log record: MESSAGE, PRIORITY, SYSLOG_IDENTIFIER and the record's own AMRD_*."""
    fields = {"MESSAGE": record.getMessage(), "PRIORITY": str(_PRIORITY.get(record.levelno, 6)),
              "SYSLOG_IDENTIFIER": IDENTIFIER}
    fields.update(getattr(record, "fields", None) or {})
    return fields


def event_fields(kind: str, state: str, detail: dict | None) -> dict[str, str]:
    """AMRD_KIND, AMRD_STATE and AMRD_<KEY> for each scalar of the event's detail (bools as 0/1)."""
    fields = {"AMRD_KIND": kind}
    if state:
        fields["AMRD_STATE"] = state
    for k, v in (detail or {}).items():
        if isinstance(v, bool):
            v = int(v)
        if isinstance(v, (str, int, float)):
            name = "AMRD_" + field_name(k)
            fields.setdefault(name, str(v))
    return fields


class JournalSocketHandler(logging.Handler):
    """Each record as one datagram to journald's native socket; a record the socket refuses (journald gone or
    its queue full: the socket never blocks; the entry too large for a datagram) goes to `fallback` (a handler
    writing `<P>message` on stderr)."""

    def __init__(self, path: str = JOURNAL_SOCKET, fallback: logging.Handler | None = None):
        super().__init__()
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.setblocking(False)  # a busy journald never stalls the control loop: the line goes to stderr
        self.fallback = fallback
        self.failed = 0

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.sock.sendto(encode_fields(entry_fields(record)), self.path)
        except OSError:
            self.failed += 1
            if self.fallback is not None:
                self.fallback.handle(record)

    def close(self) -> None:
        try:
            self.sock.close()
        finally:
            super().close()


def journal_socket(path: str = JOURNAL_SOCKET) -> bool:
    """True when journald's native socket is there to send to."""
    try:
        return stat.S_ISSOCK(os.stat(path).st_mode)
    except OSError:
        return False


class SuppressedReporter:
    """Every `interval_s`, one warning per event kind whose lines the rate limit dropped (a daemon thread;
    `stop()` ends it)."""

    def __init__(self, log: logging.Logger, rate_limit: "RateLimit", interval_s: float):
        self.log, self.rate_limit, self.interval_s = log, rate_limit, interval_s
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="amrd-journal-suppressed", daemon=True)
        self.thread.start()

    def report(self) -> int:
        """Log the dropped counts now; -> the number of kinds reported."""
        rows = self.rate_limit.flush()
        for kind, n, window in rows:
            shown = kind.rstrip(":")
            self.log.warning("%s", f"journal: {n} '{shown}' lines suppressed in the last {window:.0f} s",
                             extra={"kind": f"journal_suppressed:{kind}",
                                    "fields": {"AMRD_KIND": "journal_suppressed", "AMRD_SUPPRESSED": str(n),
                                               "AMRD_SUPPRESSED_KIND": shown}})
        return len(rows)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.report()
            except Exception:  # a logging failure must not end the reports (nor anything else)
                pass

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)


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


_REPORTER: list[SuppressedReporter] = []


def configure(level: str = "info", stream=None, journal: bool | None = None, rate_limit: RateLimit | None = None,
              socket_path: str | None = None, threaded: bool = False) -> logging.Logger:
    """Attach one handler to the `amrd` logger (replacing one configured before). `level` one of LEVELS;
    `journal` None = detect (`under_journal`); under the journal the entries go to journald's native socket
    (`socket_path`, else $AMRD_JOURNAL_SOCKET, else JOURNAL_SOCKET) when it is there, else `<P>message` lines
    on `stream`. `threaded`: the event lines written on the LineWriter's thread (see the module docstring)."""
    if level not in LEVELS:
        raise ValueError(f"log level {level!r}: expected one of {', '.join(LEVELS)}")
    stream = stream or sys.stderr
    log = unconfigure()
    use_journal = under_journal(stream) if journal is None else journal
    lines = logging.StreamHandler(stream)
    lines.setFormatter(JournalFormatter() if use_journal else PlainFormatter())
    path = socket_path or os.environ.get("AMRD_JOURNAL_SOCKET") or JOURNAL_SOCKET
    h = JournalSocketHandler(path, fallback=lines) if use_journal and journal_socket(path) else lines
    h._amrd = True  # type: ignore[attr-defined]
    limit = rate_limit or RateLimit()
    h.addFilter(limit)
    log.addHandler(h)
    log.setLevel(LEVELS[level])
    log.propagate = False
    _REPORTER.append(SuppressedReporter(log, limit, limit.interval_s))
    if threaded:
        _WRITER[0] = LineWriter(log)
    return log


def unconfigure() -> logging.Logger:
    """Write what the LineWriter holds and end it, remove the handler `configure` attached and stop its report
    timer; -> the `amrd` logger."""
    w, _WRITER[0] = _WRITER[0], None
    if w is not None:
        w.close()
    log = logging.getLogger(LOGGER)
    for h in list(log.handlers):
        if getattr(h, "_amrd", False):
            log.removeHandler(h)
            h.close()
    while _REPORTER:
        _REPORTER.pop().stop()
    return log


_LOG = logging.getLogger(LOGGER)  # the same object configure() sets up (getLogger takes logging's module lock)


def log_event(kind: str, msg: str, state: str = "", detail: dict | None = None) -> None:
    """One daemon event as one log line (`kind: msg`), at `event_level(kind, detail)`, with its journal fields:
    queued for the LineWriter's thread when there is one, else written here. `detail` is not copied: the
    caller hands it over (the daemon's are the event documents' own, never changed after)."""
    lvl = event_level(kind, detail)
    if not _LOG.isEnabledFor(lvl):
        return
    w = _WRITER[0]
    if w is not None:
        w.put((time.time(), lvl, kind, msg, state, detail))
    else:
        emit(_LOG, time.time(), lvl, kind, msg, state, detail)


def emit(log: logging.Logger, t: float, lvl: int, kind: str, msg: str, state: str, detail: dict | None) -> None:
    """Write one event line now, its record made at time `t` (the report's), through the logger's handlers."""
    text = f"{kind}: {msg}" + (f" [{state}]" if state and kind != "state" else "")
    extra = {"kind": f"{kind}:{(detail or {}).get('guard') or (detail or {}).get('to') or ''}",
             "fields": event_fields(kind, state, detail)}
    rec = log.makeRecord(log.name, lvl, __file__, 0, "%s", (text,), None, extra=extra)
    rec.created, rec.msecs = t, (t - int(t)) * 1000.0
    log.handle(rec)


def helper_threads() -> list[tuple[str, int]]:
    """The LineWriter's thread as (name, native id), for the daemon's realtime.helper_* placement (it takes the
    interpreter lock for every line it writes); [] without one."""
    w = _WRITER[0]
    t = w.thread if w is not None else None
    return [(t.name, t.native_id)] if t is not None and t.is_alive() and t.native_id is not None else []


def drain(timeout: float = 2.0) -> bool:
    """Wait (up to `timeout` s) until the LineWriter has written every line queued so far; True when it has (or
    there is no LineWriter)."""
    w = _WRITER[0]
    return True if w is None else w.drain(timeout)


class LineWriter:
    """The event lines written on a thread of their own ("amrd-journal"), in the order they were reported.
    `put` (any thread) is a queue store; with MAX_PENDING lines not written yet a line is dropped and counted,
    and the next line written is preceded by a warning saying how many."""

    MAX_PENDING = 1000

    def __init__(self, log: logging.Logger, max_pending: int = MAX_PENDING):
        self.log = log
        self.max_pending = int(max_pending)
        self.dropped = 0  # dropped since the last report (the reporters count, the writer reports)
        self.dropped_total = 0
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._run, name="amrd-journal", daemon=True)
        self.thread.start()
        atexit.register(self.close)  # a program that ends without unconfigure() still writes what is queued

    def put(self, item: tuple) -> None:
        if self._q.qsize() >= self.max_pending:
            self.dropped += 1
            self.dropped_total += 1
            return
        self._q.put(item)

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if isinstance(item, threading.Event):  # drain(): everything queued before it is written
                item.set()
                continue
            try:
                if self.dropped:
                    n, self.dropped = self.dropped, 0
                    self.log.warning("%s", f"journal: {n} lines dropped: {self.max_pending} waited to be written",
                                     extra={"kind": "journal_dropped:", "fields": {"AMRD_KIND": "journal_dropped",
                                                                                  "AMRD_DROPPED": str(n)}})
                emit(self.log, *item)
            except Exception:  # a line that cannot be written must not end the writer
                pass

    def drain(self, timeout: float) -> bool:
        """True once every line queued before this call is written (False after `timeout` s)."""
        done = threading.Event()
        self._q.put(done)
        return done.wait(timeout)

    def close(self, timeout: float = 2.0) -> None:
        """Write what is queued (bounded by `timeout`), then end the thread."""
        atexit.unregister(self.close)
        if self.thread.is_alive():
            self._q.put(None)
            self.thread.join(timeout)


_WRITER: list = [None]  # the LineWriter of the configured logger (configure(threaded=True)), or None
