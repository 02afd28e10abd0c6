"""Mode selection off the control thread.

At every switching time t_k = t_start + k·dT the daemon applies a mode chosen by `select_mode` on a
prediction from the current estimate. To have the result before t_k without delaying the tick, the
daemon submits at t_k − lead (realtime.selection_lead_s) the state predicted to t_k (the measured
w and φ extrapolated with the current w_dot and φ̇, the obstacles extrapolated with their measured
velocity) and the selector computes it:

  process  a worker process (a fresh interpreter, spawn semantics, connected by a socketpair wrapped in
           multiprocessing's Connection); the control thread packs the Prediction into a bytes record and
           polls the pipe (default). The records (amrd.runtime.selwire) are a struct header and the arrays'
           bytes, the result's the same: no pickle on the control thread. The trajectory goes as its own
           record (pickled) only when it is not the object the worker already has, before the request that
           uses it, and again on every new worker's connection; the start-up handshake (the build, then
           "ready") is pickled, once;
  thread   a worker thread (shares the GIL: disturbs the loop, kept for comparison);
  inline   computed synchronously inside submit() (deterministic; for lock-step HIL and tests).

Observers (measurements, e.g. the bench's): each of `on_submit` is called with (seq, prediction) when a
submission arrives, each of `on_take` with (seq, result or None) when the daemon takes one; one that raises is
counted in `observer_errors`. `paused` drops submissions (every t_k then keeps the current mode, as a
late result does): the loop measured without selection work, the worker process kept.

`take(seq, wait)` blocks up to `wait` seconds for a given result (realtime.selection_wait: true makes the
daemon wait at t_k, which makes a lock-step run with a worker process deterministic too). A result that is not
there at t_k is a "late" fallback: the current mode is kept for one more period.

The worker process may die mid-run: killed (EOF on the pipe, the process gone), stopped (SIGSTOP, a hang: a
submission unanswered for STALL_PERIODS switching periods) or answering garbage (a record that does not
decode, or names a mode outside the table). Then, on the control thread and without waiting for anything (no
syscall there blocks), the worker's connection is closed, SIGKILL is sent (it ends a stopped process too; but
see the pipe's end below), and every request still pending, and every one submitted until a new worker is
ready, is answered at once by the grounded result (mode 0, `fallback`): the current mode runs to the next
switching time and the robot grounds there through the ordinary smooth switch, never an abrupt stop. The
process is handed (queued) to the reaper thread ("amrd-selector-reaper", one per selector, started with the
process worker) that waits for its exit (up to REAP_WAIT_S) and only then appends the loss's journal line.
When the pipe's end revealed the loss (EOF or a socket error: the process is ending), the reaper first gives
it ENDED_WAIT_S to end by itself and words the line from its exit status, "the process ended (signal 9)" /
"(exit 1)", or "the pipe failed (...)" if it had not ended; only then does it send the SIGKILL. So the line
arrives a few ms after the loss (`has_events()` turns true then; up to ENDED_WAIT_S + REAP_WAIT_S for a
process that will not end); the grounded answers, `lost`, `worker_state` and the restart's schedule do not
wait for it. A new worker is started in a thread after a back-off (RESTART_BACKOFF_S, doubling to
RESTART_BACKOFF_MAX_S, back to the first after RESTART_RESET_S of service); the process being reaped is the
reaper's alone, never taken for the new worker. `lost` counts the losses, `restarts` the workers started
again; `take_events()` hands the daemon one line per loss for its journal. `close()` ends the reaper once the
processes still queued are reaped (bounded): no thread is left behind, nor an unreaped process. A worker that
cannot be started at open degrades to inline (reported once, `degraded_reason`). A request that cannot be
packed (a malformed Prediction, a trajectory that does not pickle) is answered grounded at once, as a
selection error in the worker would be; a request the worker cannot decode ends the worker (exit 1, one line
on its stderr), which is then lost as above.
"""
from __future__ import annotations

import collections
import queue
import select
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection

import numpy as np

from amrd.control.selection import select_mode
from amrd.model.modes import mode_table
from amrd.runtime import realtime, selwire
from amrd.runtime.selwire import SelResult, WireError

STALL_PERIODS = 2.0  # a submission unanswered this many switching periods: the worker is stopped or hung
RESTART_BACKOFF_S = 1.0
RESTART_BACKOFF_MAX_S = 60.0
RESTART_RESET_S = 60.0  # a worker that served this long resets the back-off
ENDED_WAIT_S = 0.5  # a worker whose pipe ended is given this long to end by itself (its status in the line)
REAP_WAIT_S = 2.0  # a lost worker's exit awaited this long after SIGKILL, on the reaper thread (a few ms)


def _compute(build, table, controller, pred, current, seq) -> SelResult:
    try:
        s = select_mode(build, table, pred, current=current, controller=controller)
        return SelResult(seq, s.index, np.asarray(s.lifted, dtype=bool), bool(s.fallback), s.reason,
                         float(s.elapsed_ms), dict(s.rejected))
    except Exception as e:  # a selection failure must never take the loop down: all grounded
        return SelResult(seq, 0, np.zeros(build.n, dtype=bool), True, f"selection error: {type(e).__name__}: {e}",
                         0.0, {})


def _worker_main(conn):
    """Entry point of the worker process: the pickled handshake, then records (amrd.runtime.selwire) until
    an empty one (the selector's close) or the pipe's end. A record that does not decode ends the worker."""
    build, kind, controller = conn.recv()
    table = mode_table(build, kind)
    conn.send(("ready", len(table)))
    trajectory = None
    while True:
        try:
            buf = conn.recv_bytes()
        except (EOFError, OSError):
            return
        if not buf:
            return
        try:
            if selwire.record_kind(buf) == "trajectory":
                trajectory = selwire.unpack_trajectory(buf)
                continue
            seq, pred, current = selwire.unpack_request(buf, trajectory)
        except WireError as e:
            raise SystemExit(f"amrd selection worker: {e}") from None
        if trajectory is None:
            r = grounded(build.n, seq, "selection worker: a request before any trajectory: all grounded")
        else:
            r = _compute(build, table, controller, pred, current, seq)
        conn.send_bytes(selwire.pack_result(r))


def grounded(n: int, seq: int, reason: str) -> SelResult:
    """The answer when no worker can give one: every axis grounded (mode 0), as a fallback."""
    return SelResult(seq, 0, np.zeros(n, dtype=bool), True, reason, 0.0, {})


def valid_result(r, table_size: int, n: int) -> str | None:
    """None for a well-formed result of the worker, else what is wrong with it (one line)."""
    if not isinstance(r, SelResult):
        return f"not a selection result ({type(r).__name__})"
    if not isinstance(r.seq, (int, np.integer)) or isinstance(r.seq, bool):
        return f"seq {r.seq!r} is not an integer"
    if not isinstance(r.index, (int, np.integer)) or isinstance(r.index, bool) or not 0 <= r.index < table_size:
        return f"mode {r.index!r} outside the table (0..{table_size - 1})"
    lifted = r.lifted if type(r.lifted) is np.ndarray else np.asarray(r.lifted)
    if lifted.shape != (n,) or lifted.dtype.kind != "b":
        return f"lifted of shape {lifted.shape} / {lifted.dtype}, expected ({n},) bool"
    return None


def spawn_worker(build, kind: str, controller: str, timeout: float):
    """Start `python -m amrd.runtime.selector --fd N` on a socketpair wrapped in multiprocessing's
    Connection (spawn semantics without re-importing the caller's __main__), send the build (pickled, the
    only pickled message besides the "ready"; the requests and results are selwire's records), wait (up to
    `timeout`) for its "ready". -> (Popen, Connection, realtime report); raises
    OSError / EOFError / TimeoutError."""

    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "amrd.runtime.selector", "--fd", str(b.fileno())],
                                pass_fds=(b.fileno(),), stdin=subprocess.DEVNULL, close_fds=True)
    except OSError:
        a.close()
        b.close()
        raise
    b.close()
    report = realtime.worker(proc.pid, build.section("realtime"))
    conn = Connection(a.detach())
    try:
        conn.send((build, kind, controller))
        if not conn.poll(timeout):
            raise TimeoutError("worker process did not start within %.0f s" % timeout)
        conn.recv()
    except BaseException:
        conn.close()
        stop_process(proc)
        raise
    return proc, conn, report


def ended(code: int | None, e: BaseException) -> str:
    """What ended the pipe, from the process's exit status `code` (None: not ended): 'the process ended
    (signal 9)' / '(exit 1)', or 'the pipe failed (Type: msg)'."""
    if code is None:
        return f"the pipe failed ({type(e).__name__}: {e})"
    return "the process ended " + (f"(signal {-code})" if code < 0 else f"(exit {code})")


def lost_event(pid, why: str, pending: list, lost: int, restart_in_s: float) -> tuple:
    """The journal line of a worker lost: (msg, detail)."""
    k = f"t_{pending[0]}" if pending else "the next switching time"
    return (f"selection worker (pid {pid}) lost: {why}; keeping the current mode, all grounded at {k}; "
            f"restart {lost} in {restart_in_s:g} s",
            {"why": why, "pid": pid, "lost": lost, "restart_in_s": restart_in_s, "pending": pending})


def exit_within(proc, timeout: float) -> int | None:
    """The process's exit status once it has ended and is reaped, None if not within `timeout` seconds."""
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        return None


def reap(proc, events, event: tuple, pipe_error: BaseException | None) -> None:
    """The reaper thread's work for a lost worker: its exit awaited (bounded), then its journal line appended
    to `events`. `event`: lost_event's arguments. When the pipe's end revealed the loss (`pipe_error`), the
    process is given ENDED_WAIT_S to end by itself, the line's why is `ended` of that status, and only then is
    SIGKILL sent; otherwise SIGKILL was sent at the loss."""
    pid, why, *rest = event
    code = None
    if pipe_error is not None:
        code = exit_within(proc, ENDED_WAIT_S)
        why = ended(code, pipe_error)
        if code is None:
            try:
                proc.kill()
            except OSError:
                pass
    if code is None:
        exit_within(proc, REAP_WAIT_S)
    events.append(lost_event(pid, why, *rest))


def reaper_main(q: queue.SimpleQueue, events) -> None:
    """The reaper thread: `reap` each (proc, event, pipe_error) of `q` in turn, until None."""
    while True:
        item = q.get()
        if item is None:
            return
        proc, event, pipe_error = item
        try:
            reap(proc, events, event, pipe_error)
        except Exception:  # the line must come all the same, as worded at the loss
            events.append(lost_event(*event))


def stop_process(proc) -> None:
    """SIGKILL (works on a stopped process too) and reap, bounded."""
    if proc is None:
        return
    if proc.poll() is None:
        try:
            proc.kill()
        except OSError:
            pass
    try:
        proc.wait(timeout=2.0)
    except subprocess.TimeoutExpired:
        pass


class Selector:
    def __init__(self, build, table, controller: str, worker: str = "process"):
        if worker not in ("process", "thread", "inline"):
            raise ValueError(f"realtime.selection_worker: got {worker!r}, expected process, thread or inline")
        self.build = build
        self.table = table
        self.controller = controller
        self.worker = worker
        self.requested_worker = worker
        self._results: dict[int, SelResult] = {}
        self._proc = None
        self._conn = None
        self._thread = None
        self._q: queue.SimpleQueue | None = None
        self._out: queue.SimpleQueue | None = None
        self.degraded_reason: str | None = None
        self.worker_report: list = []  # realtime.worker() reports for the worker process
        self.on_submit: list = []  # callables (seq, Prediction) -> None
        self.on_take: list = []  # callables (seq, SelResult | None) -> None
        self.observer_errors = 0
        self.paused = False
        self.lost = 0  # worker processes lost mid-run
        self.restarts = 0  # worker processes started again
        self.worker_state = "up" if worker == "process" else worker  # process: up | down | starting
        self._pending: dict[int, float] = {}  # seq -> monotonic time submitted, unanswered
        self._events: collections.deque = collections.deque()  # (msg, detail) for the journal; the reaper appends
        self._reap_q: queue.SimpleQueue = queue.SimpleQueue()  # (proc, event, pipe_error) of lost workers
        self._reaper: threading.Thread | None = None  # reaper_main on _reap_q, while the process worker is used
        self._backoff = RESTART_BACKOFF_S
        self._restart_at: float | None = None
        self._t_up = time.monotonic()
        self._starting: threading.Thread | None = None
        self._started = None  # (proc, conn, report) or an error string, from the restart thread
        self._poller = None  # select.poll on the fd of self._poller_of (the worker's connection)
        self._poller_of = None
        self._sent_traj = None  # the trajectory object last sent on the connection self._sent_on
        self._sent_on = None

    @property
    def worker_pid(self) -> int | None:
        """pid of the worker process (None unless the worker is a running process)."""
        return self._proc.pid if self._proc is not None else None

    def _notify(self, observers, *args) -> None:
        for ob in observers:
            try:
                ob(*args)
            except Exception:  # a measurement must never cost a selection
                self.observer_errors += 1

    # ---- lifecycle
    def start(self, timeout: float = 60.0) -> None:
        if self.worker == "process":
            self._reaper_running()
            try:
                self._proc, self._conn, self.worker_report = spawn_worker(self.build, self.table.kind,
                                                                          self.controller, timeout)
                self._t_up = time.monotonic()
            except TimeoutError as e:
                self._degrade(str(e))
            except (EOFError, OSError) as e:
                self._degrade(f"worker process failed at start: {e}")
        elif self.worker == "thread":
            self._q = queue.SimpleQueue()
            self._out = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._thread_main, name="amrd-selector", daemon=True)
            self._thread.start()

    def _thread_main(self):
        while True:
            msg = self._q.get()
            if msg is None:
                return
            seq, pred, current = msg
            self._out.put(_compute(self.build, self.table, self.controller, pred, current, seq))

    def _degrade(self, reason: str) -> None:
        self.degraded_reason = reason
        self.worker = "inline"
        self._kill_proc()

    def _reaper_running(self) -> threading.Thread:
        """The reaper thread, started if it is not running: at start (the daemon's open, before the loop thread
        takes its real-time policy, which a thread inherits), so that a loss only queues its process."""
        if self._reaper is None or not self._reaper.is_alive():
            self._reaper = threading.Thread(target=reaper_main, args=(self._reap_q, self._events),
                                            name="amrd-selector-reaper", daemon=True)
            self._reaper.start()
        return self._reaper

    def helper_threads(self) -> list[tuple[str, int]]:
        """The reaper thread as (name, native id), for the daemon's realtime.helper_* placement (it takes the
        interpreter lock when it reports a loss); [] without one."""
        t = self._reaper
        return [(t.name, t.native_id)] if t is not None and t.is_alive() and t.native_id is not None else []

    def _close_conn(self) -> None:
        """The worker's connection closed (its end of the pipe; never raises) and forgotten."""
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None

    def _kill_proc(self):
        self._close_conn()
        stop_process(self._proc)
        self._proc = None

    # ---- a worker lost mid-run: grounded answers, restart with back-off
    def _lose(self, why: str, pipe_error: BaseException | None = None) -> None:
        """The worker is unusable: close its connection, send SIGKILL, answer what is pending grounded, schedule
        a restart, and queue the process for the reaper thread, which appends the journal line once it has
        exited (nothing here waits). `pipe_error`: the pipe's end revealed the loss (the process ending): the
        reaper words the line from its exit status (`reap`) and sends the SIGKILL if it does not end by
        itself; `why` is then what the grounded answers say, the status known at the loss."""
        pid, proc = self.worker_pid, self._proc
        self._close_conn()
        self._proc = None
        if proc is not None and pipe_error is None and proc.poll() is None:  # poll: waitpid without waiting
            try:
                proc.kill()
            except OSError:
                pass
        self.lost += 1
        self.worker_state = "down"
        pending = sorted(self._pending)
        for seq in pending:
            self._results[seq] = grounded(self.build.n, seq, f"selection worker lost ({why}): all grounded")
        self._pending.clear()
        now = time.monotonic()
        if now - self._t_up >= RESTART_RESET_S:
            self._backoff = RESTART_BACKOFF_S
        self._restart_at = now + self._backoff
        event = (pid, why, pending, self.lost, self._backoff)
        self._backoff = min(RESTART_BACKOFF_MAX_S, 2.0 * self._backoff)
        if proc is None:  # nothing to reap (a connection without a process)
            self._events.append(lost_event(*event))
            return
        self._reap_q.put((proc, event, pipe_error))
        self._reaper_running()

    def _restart_main(self) -> None:
        try:
            self._started = spawn_worker(self.build, self.table.kind, self.controller, 60.0)
        except BaseException as e:  # reported by _service; the next attempt after the back-off
            self._started = f"{type(e).__name__}: {e}"

    def _service(self) -> None:
        """Called by submit / peek / take (the control thread): start a restart when due, adopt a worker
        that is ready, declare a silent one lost."""
        if self.requested_worker != "process" or self.worker != "process":
            return
        now = time.monotonic()
        if self._conn is None:
            if self._starting is None and self._restart_at is not None and now >= self._restart_at:
                self._started = None
                self.worker_state = "starting"
                self._starting = threading.Thread(target=self._restart_main, name="amrd-selector-restart",
                                                  daemon=True)
                self._starting.start()
            elif self._starting is not None and not self._starting.is_alive():
                self._starting, got = None, self._started
                if isinstance(got, tuple):
                    self._proc, self._conn, self.worker_report = got
                    self.restarts += 1
                    self.worker_state, self._t_up, self._restart_at = "up", now, None
                else:
                    self.worker_state = "down"
                    self._restart_at = now + self._backoff
                    self._events.append((f"selection worker restart failed: {got}; next in {self._backoff:g} s",
                                         {"why": str(got), "restart_in_s": self._backoff}))
                    self._backoff = min(RESTART_BACKOFF_MAX_S, 2.0 * self._backoff)
            return
        if self._pending and now - min(self._pending.values()) > STALL_PERIODS * self.build.dT:
            self._lose(f"no answer for {now - min(self._pending.values()):.1f} s (stopped or hung)")

    def has_events(self) -> bool:
        """Something for `take_events` (the daemon asks every tick: no list built when there is nothing)."""
        return bool(self._events)

    def take_events(self) -> list:
        """[(msg, detail)] since the last call: one per worker lost (appended by the reaper once the process
        has exited) or restart failed."""
        out = []
        for _ in range(len(self._events)):  # those there now (the reaper appending meanwhile: the next call)
            out.append(self._events.popleft())
        return out

    def close(self) -> None:
        if self._starting is not None:
            self._starting.join(timeout=65.0)
            got, self._starting = self._started, None
            if isinstance(got, tuple):
                self._proc, self._conn, _ = got
        if self.worker == "process" and self._conn is not None:
            try:
                self._conn.send_bytes(b"")  # the empty record: the worker returns
            except (OSError, BrokenPipeError):
                pass
            if self._proc is not None:
                try:
                    self._proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    pass
        self._kill_proc()
        if self._reaper is not None:  # the lost workers still queued are reaped and their lines appended first
            waits = 1 + self._reap_q.qsize()
            self._reap_q.put(None)
            self._reaper.join(timeout=waits * (ENDED_WAIT_S + REAP_WAIT_S) + 1.0)
            self._reaper = None
        if self._thread is not None:
            self._q.put(None)
            self._thread.join(timeout=5.0)
            self._thread = None

    # ---- use
    def submit(self, seq: int, pred, current) -> None:
        """Non-blocking (except 'inline', which computes here)."""
        self._notify(self.on_submit, seq, pred)
        if self.paused:
            return
        current = np.asarray(current, dtype=bool)
        if self.worker == "process":
            self._service()
            if self._conn is not None:
                try:
                    records = self._records(seq, pred, current)
                except WireError as e:  # nothing the worker could select on: grounded, as a selection error
                    self._results[seq] = grounded(self.build.n, seq, f"selection request not sent: {e}: all grounded")
                    return
                try:
                    for rec in records:
                        self._conn.send_bytes(rec)
                    self._sent_traj, self._sent_on = pred.trajectory, self._conn
                    self._pending[seq] = time.monotonic()
                    return
                except (OSError, BrokenPipeError, EOFError, ValueError) as e:
                    self._lose(f"the pipe failed ({type(e).__name__}: {e})")
            self._results[seq] = grounded(self.build.n, seq, "selection worker not running: all grounded")
            return
        if self.worker == "thread":
            self._q.put((seq, pred, current))
            return
        self._results[seq] = _compute(self.build, self.table, self.controller, pred, current, seq)

    def _records(self, seq: int, pred, current) -> tuple:
        """The records for the worker: the request, preceded by the trajectory's when the worker on this
        connection does not have that object yet (WireError when one cannot be packed)."""
        req = selwire.pack_request(seq, pred, current)
        if pred.trajectory is self._sent_traj and self._sent_on is self._conn:
            return (req,)
        return selwire.pack_trajectory(pred.trajectory), req

    def _ready(self, timeout: float) -> bool:
        """Something to read on the worker's pipe (a result, or its end) within `timeout` seconds: one poll(2)
        on a poller kept for the connection (Connection.poll builds and tears down a selector every call,
        and the daemon asks on every tick of the pitch window)."""
        conn = self._conn
        if self._poller_of is not conn:
            self._poller = select.poll()
            self._poller.register(conn.fileno(), select.POLLIN)
            self._poller_of = conn
        return bool(self._poller.poll(max(0.0, timeout) * 1e3))  # [ms]

    def _drain(self, timeout: float = 0.0) -> None:
        if self.worker == "process":
            self._service()
        if self.worker == "process" and self._conn is not None:
            try:
                deadline = time.monotonic() + timeout
                while self._ready(deadline - time.monotonic()):
                    r = selwire.unpack_result(self._conn.recv_bytes(), self.build.n)
                    bad = valid_result(r, len(self.table), self.build.n)
                    if bad is not None:
                        self._lose(f"garbage from the worker: {bad}")
                        return
                    self._pending.pop(int(r.seq), None)
                    self._results[int(r.seq)] = r
                    deadline = 0.0
            except (EOFError, OSError) as e:  # the other end closed or reset: the process is gone
                self._lose(ended(self._proc.poll() if self._proc is not None else None, e), pipe_error=e)
            except WireError as e:  # a record that does not decode: the worker is unusable
                self._lose(f"garbage from the worker: {e}")
            except Exception as e:  # anything else the worker's bytes caused: unusable too
                self._lose(f"garbage from the worker: {type(e).__name__}: {str(e)[:80]}")
        elif self.worker == "thread":
            try:
                r = self._out.get(timeout=timeout) if timeout > 0 else self._out.get_nowait()
                self._results[r.seq] = r
                while True:
                    r = self._out.get_nowait()
                    self._results[r.seq] = r
            except queue.Empty:
                pass

    def peek(self, seq: int) -> SelResult | None:
        """The result for `seq` if it has arrived (never waits); it stays there for `take`."""
        if seq not in self._results:
            self._drain(0.0)
        return self._results.get(seq)

    def take(self, seq: int, wait: float = 0.0) -> SelResult | None:
        """The result for `seq` if it is there (waiting up to `wait` seconds); older results are dropped."""
        deadline = time.monotonic() + wait
        while True:
            if seq in self._results:
                break
            remaining = deadline - time.monotonic()
            self._drain(max(0.0, remaining) if wait > 0 else 0.0)
            if seq in self._results or remaining <= 0:
                break
        r = self._results.pop(seq, None)
        for k in [k for k in self._results if k < seq]:
            del self._results[k]
        self._notify(self.on_take, seq, r)
        return r


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="amrd mode-selection worker (started by the daemon)")
    ap.add_argument("--fd", type=int, required=True)
    _a = ap.parse_args()
    from amrd.runtime import selector as _mod  # the real module (not __main__), as every importer sees it

    _mod._worker_main(Connection(_a.fd))
