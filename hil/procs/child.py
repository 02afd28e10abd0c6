"""A HIL part in a process of its own, driven over its stdin/stdout with one JSON document per line.

The parent writes the setup document as the first line (the prepared build, the scenario, the seed, the
file descriptors it passed), the child answers {"ok": true, "ready": true, "pid": ...} once it runs, then
one reply per request. Every wait is bounded; stderr is drained into a bounded tail (the last lines are
quoted when the child fails); `close()` asks the child to quit, then stops it by its pid.
"""
from __future__ import annotations

import json
import os
import selectors
import subprocess
import sys
import threading
import time


class ChildError(RuntimeError):
    pass


class Child:
    def __init__(self, module: str, setup: dict, pass_fds=(), timeout: float = 30.0, startup_timeout: float = 120.0,
                 cpus=(), own_session: bool = False):
        """`cpus`: the CPUs the child runs on (its main thread placed before it reads its setup, so every thread
        it starts inherits them; empty: wherever the scheduler puts it). `own_session`: the child leads a session
        of its own (setsid): where the kernel groups processes by session before it shares the CPUs between them
        (sched_autogroup_enabled), the child and its children get a session's share of the host instead of
        a part of this one's; it is still stopped by its pid, and it ends when its stdin closes."""
        self.name = module.rsplit(".", 1)[-1]
        self.timeout = timeout
        self.proc = subprocess.Popen([sys.executable, "-m", module], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, bufsize=1, pass_fds=tuple(pass_fds),
                                     close_fds=True, start_new_session=own_session)
        self.pid = self.proc.pid
        if cpus:
            try:
                os.sched_setaffinity(self.pid, set(cpus))
            except (OSError, AttributeError) as e:
                self.proc.kill()
                self.proc.wait(timeout)
                raise ChildError(f"{self.name}: cannot place it on CPUs {sorted(cpus)} ({e}): pick CPUs of this "
                                 f"host ({sorted(os.sched_getaffinity(0))}) for --child-cpus") from None
        self._err: list[str] = []
        self._err_thread = threading.Thread(target=self._drain_err, name=f"{self.name}-stderr", daemon=True)
        self._err_thread.start()
        self._lock = threading.Lock()
        t0 = time.monotonic()
        try:
            self._write(setup)
            first = self._read(startup_timeout)
        except BaseException:
            self.close()
            raise
        self.startup_s = time.monotonic() - t0
        self.sched = first.get("sched", "")
        if not first.get("ready"):
            self.close()
            raise ChildError(f"{self.name} process did not start: {first.get('error', first)}")

    def _drain_err(self) -> None:
        for line in self.proc.stderr:
            self._err.append(line)
            del self._err[:-100]

    def stderr_tail(self, chars: int = 1500) -> str:
        return "".join(self._err)[-chars:]

    def _write(self, doc: dict) -> None:
        try:
            self.proc.stdin.write(json.dumps(doc) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            raise ChildError(f"{self.name} process is gone (rc={self.proc.poll()}): {self.stderr_tail()}") from None

    def _read(self, timeout: float) -> dict:
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        try:
            if not sel.select(timeout):
                raise ChildError(f"{self.name} process did not answer within {timeout:g} s: {self.stderr_tail()}")
        finally:
            sel.close()
        line = self.proc.stdout.readline()
        if not line:
            self._err_thread.join(timeout=2.0)
            raise ChildError(f"{self.name} process ended (rc={self.proc.poll()}): {self.stderr_tail()}")
        return json.loads(line)

    def request(self, timeout: float | None = None, **req) -> dict:
        with self._lock:
            self._write(req)
            rep = self._read(self.timeout if timeout is None else timeout)
        if not rep.get("ok", False):
            raise ChildError(f"{self.name} process: {req.get('op')}: {rep.get('error', rep)}")
        return rep

    def close(self) -> None:
        p = self.proc
        try:
            if p.poll() is None:
                try:
                    p.stdin.write(json.dumps({"op": "quit"}) + "\n")
                    p.stdin.flush()
                except (BrokenPipeError, OSError, ValueError):
                    pass
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.terminate()  # Popen.terminate signals this child only (by its pid)
                    try:
                        p.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait(timeout=5)
        finally:
            for s in (p.stdin, p.stdout):
                try:
                    s.close()
                except Exception:
                    pass


def reply(doc: dict) -> None:
    """Child side: one reply line on stdout."""
    sys.stdout.write(json.dumps(doc, default=float) + "\n")
    sys.stdout.flush()


def apply_priority(prio: int) -> str:
    """Child side: SCHED_FIFO at `prio` for this process (0: leave the default). What was done, one line."""
    import os

    if not prio:
        return "SCHED_OTHER (default)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(prio)))
        return f"SCHED_FIFO {int(prio)}"
    except (OSError, AttributeError) as e:
        return f"SCHED_FIFO {int(prio)} NOT applied: {e}"


def rss_kb(pid: int | str = "self") -> int:
    """VmRSS of process `pid` [kB] (0 where /proc is not readable or the process is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def memory_kb(pid: int | str = "self") -> dict:
    """{rss, anon, file, shmem} of process `pid` [kB] from /proc/PID/status (VmRSS = RssAnon + RssFile +
    RssShmem; zeros where /proc is not readable or the process is gone). `anon` is the process's own memory
    (heap, allocator arenas, stacks, Python's objects); `file` the pages of its mapped files, its libraries'
    code among them, which the kernel pages in as code first runs and may evict and page in again."""
    keys = {"VmRSS:": "rss", "RssAnon:": "anon", "RssFile:": "file", "RssShmem:": "shmem"}
    out = dict.fromkeys(keys.values(), 0)
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                k = line.split(":", 1)[0] + ":"
                if k in keys:
                    out[keys[k]] = int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return out


class Requests:
    """Child side: the parent's requests, read by a thread from stdin into a list the main loop takes
    from between Syncs (so the plant and the recorder are only ever touched by the main loop)."""

    def __init__(self, stream=None):
        self._stream = stream or sys.stdin
        self._lock = threading.Lock()
        self._items: list[dict] = []
        self.eof = threading.Event()
        self._t = threading.Thread(target=self._main, name="requests", daemon=True)
        self._t.start()

    def _main(self) -> None:
        for line in self._stream:
            try:
                req = json.loads(line)
            except ValueError:
                req = {"op": "?", "error": "bad json"}
            with self._lock:
                self._items.append(req)
            if req.get("op") == "quit":
                break
        self.eof.set()

    def take(self) -> list[dict]:
        with self._lock:
            items, self._items = self._items, []
        return items
