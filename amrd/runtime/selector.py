"""Mode selection off the control thread.

At every switching time t_k = t_start + k·dT the daemon applies a mode chosen by `select_mode` on a
prediction from the current estimate. To have the result before t_k without delaying the tick, the
daemon submits at t_k − lead (realtime.selection_lead_s) the state predicted to t_k (the measured
w and φ extrapolated with the current w_dot and φ̇, the obstacles extrapolated with their measured
velocity) and the selector computes it:

  process  a worker process (a fresh interpreter, spawn semantics, connected by a socketpair with
           multiprocessing's pickling Connection); the control thread only pickles a small Prediction and polls the pipe (default);
  thread   a worker thread (shares the GIL: disturbs the loop, kept for comparison);
  inline   computed synchronously inside submit() (deterministic; for lock-step HIL and tests).

Observers (measurements, e.g. the bench's): each of `on_submit` is called with (seq, prediction) when a
submission arrives, each of `on_take` with (seq, result or None) when the daemon takes one; one that raises is
counted in `observer_errors`. `paused` drops submissions (every t_k then keeps the current mode, as a
late result does): the loop measured without selection work, the worker process kept.

`take(seq, wait)` blocks up to `wait` seconds for a given result (realtime.selection_wait: true makes the
daemon wait at t_k, which makes a lock-step run with a worker process deterministic too). A result that is not
there at t_k is a "late" fallback: the current mode is kept for one more period. If the worker
process dies, the selector degrades to inline and reports it once.
"""
from __future__ import annotations

import queue
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from dataclasses import dataclass

import numpy as np

from ..control.selection import select_mode
from ..model.modes import mode_table


@dataclass
class SelResult:
    seq: int
    index: int
    lifted: np.ndarray
    fallback: bool
    reason: str
    elapsed_ms: float
    rejected: dict


def _compute(build, table, controller, pred, current, seq) -> SelResult:
    try:
        s = select_mode(build, table, pred, current=current, controller=controller)
        return SelResult(seq, s.index, np.asarray(s.lifted, dtype=bool), bool(s.fallback), s.reason,
                         float(s.elapsed_ms), dict(s.rejected))
    except Exception as e:  # a selection failure must never take the loop down: all grounded
        return SelResult(seq, 0, np.zeros(build.n, dtype=bool), True, f"selection error: {type(e).__name__}: {e}",
                         0.0, {})


def _worker_main(conn):
    """Entry point of the worker process."""
    build, kind, controller = conn.recv()
    table = mode_table(build, kind)
    conn.send(("ready", len(table)))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        seq, pred, current = msg
        conn.send(_compute(build, table, controller, pred, current, seq))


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
            # A fresh interpreter (`python -m amrd.runtime.selector --fd N`) connected by a socketpair
            # wrapped in multiprocessing's Connection (pickled messages): spawn semantics without
            # re-importing the caller's __main__, so any program (pytest, a script, the CLI) can use it.
            a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                self._proc = subprocess.Popen([sys.executable, "-m", "amrd.runtime.selector", "--fd", str(b.fileno())],
                                              pass_fds=(b.fileno(),), stdin=subprocess.DEVNULL, close_fds=True)
            except OSError as e:
                a.close()
                b.close()
                self._degrade(f"worker process not started: {e}")
                return
            b.close()
            from . import realtime

            self.worker_report = realtime.worker(self._proc.pid, self.build.section("realtime"))
            self._conn = Connection(a.detach())
            try:
                self._conn.send((self.build, self.table.kind, self.controller))
                if not self._conn.poll(timeout):
                    self._degrade("worker process did not start within %.0f s" % timeout)
                    return
                self._conn.recv()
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

    def _kill_proc(self):
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.terminate()
            try:
                self._proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=2.0)
            self._proc = None

    def close(self) -> None:
        if self.worker == "process" and self._conn is not None:
            try:
                self._conn.send(None)
            except (OSError, BrokenPipeError):
                pass
            if self._proc is not None:
                try:
                    self._proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    pass
        self._kill_proc()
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
            try:
                self._conn.send((seq, pred, current))
                return
            except (OSError, BrokenPipeError, EOFError, ValueError) as e:
                self._degrade(f"worker process lost: {e}")
        if self.worker == "thread":
            self._q.put((seq, pred, current))
            return
        self._results[seq] = _compute(self.build, self.table, self.controller, pred, current, seq)

    def _drain(self, timeout: float = 0.0) -> None:
        if self.worker == "process" and self._conn is not None:
            try:
                deadline = time.monotonic() + timeout
                while self._conn.poll(max(0.0, deadline - time.monotonic())):
                    r = self._conn.recv()
                    self._results[r.seq] = r
                    timeout = 0.0
                    deadline = 0.0
            except Exception as e:  # EOF, OSError, unpickling: the worker is unusable
                self._degrade(f"worker process lost: {type(e).__name__}: {e}")
            if self._proc is not None and self._proc.poll() is not None:
                self._degrade("worker process died")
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
    from amrd.runtime import selector as _mod  # the real module, so results unpickle as amrd.runtime.selector.*

    _mod._worker_main(Connection(_a.fd))
