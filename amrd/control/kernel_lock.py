"""One process at a time loads or writes the control kernel's numba cache.

numba saves a gufunc as two cache files (the kernel and its gufunc wrapper); two processes compiling it at the
same moment can leave them mismatched, and every later call of the gufunc then crashes the process with a
segmentation fault (github.com/numba/numba/issues/10128, open in numba 0.68). On a fresh install the daemon
and its selection worker, the HIL's node and mocap processes, a fleet's robots or a test run's workers all
import the kernel at once, so amrd.control.kernel holds an exclusive lock (flock) on a file beside the cache
while its functions are decorated (compiled, or loaded from the cache), and releases it at the end of its
import. The lock is released by the kernel when the process ends, whatever happens.
"""
from __future__ import annotations

import fcntl
import os
import tempfile

LOCK_NAME = "amrd-kernel-cache.lock"


def lock_dirs(module_file: str) -> list[str]:
    """Where the lock file may live, in numba's own order: $NUMBA_CACHE_DIR, the module's __pycache__, then
    the temporary directory (numba's user-wide cache is per user; a lock there would not be shared)."""
    out = []
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        out.append(env)
    out.append(os.path.join(os.path.dirname(os.path.abspath(module_file)), "__pycache__"))
    out.append(tempfile.gettempdir())
    return out


class CacheLock:
    """flock(LOCK_EX) on the first lock file that can be opened; none (a no-op) where none can."""

    def __init__(self, module_file: str):
        self.path = None
        self._fd = None
        for d in lock_dirs(module_file):
            try:
                os.makedirs(d, exist_ok=True)
                path = os.path.join(d, LOCK_NAME)
                self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
                self.path = path
                break
            except OSError:
                continue

    def acquire(self) -> "CacheLock":
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_EX)
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None


def cache_writable(probe) -> bool:
    """Whether numba can cache a kernel of `probe`'s module: it writes the cache next to that module's file, or
    under NUMBA_CACHE_DIR; where neither is writable cache=True is refused at decoration (then compile in memory
    at every start). `probe`: a function of that module, never called, only decorated."""
    import numba

    try:
        numba.njit(cache=True)(probe)
        return True
    except RuntimeError:
        return False
