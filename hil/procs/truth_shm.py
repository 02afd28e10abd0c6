"""The plant's ground truth shared between the nodes' process (writer) and the mocap's (reader).

The mocap is a camera: it samples the world at its own instants, whatever the plant's process is doing.
The world is one small block of shared memory (an anonymous `memfd`, handed to both children by
`pass_fds`: no file, no name) under a sequence lock: the writer makes the counter odd, writes, makes it
even; a reader copies and accepts the copy only if the counter was even and unchanged (bounded retries).

Layout (float64): [counter, x, y, theta, m, obstacle_0 x, y, ..., obstacle_{m-1} x, y], m <= max_obstacles.
"""
from __future__ import annotations

import mmap
import os

import numpy as np

READ_RETRIES = 1000


def size_for(max_obstacles: int) -> int:
    return 8 * (5 + 2 * int(max_obstacles))


def create(max_obstacles: int) -> int:
    """A new memfd of the right size; the caller passes the fd to the children and closes its own copy."""
    fd = os.memfd_create("amr-hil-truth", 0)
    os.ftruncate(fd, size_for(max_obstacles))
    return fd


class Truth:
    def __init__(self, fd: int, max_obstacles: int):
        self.max_obstacles = int(max_obstacles)
        self._mm = mmap.mmap(fd, size_for(max_obstacles), mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
        self._a = np.frombuffer(self._mm, dtype=np.float64)
        self.torn_reads = 0  # copies rejected because the writer was in the middle of an update

    def write(self, w, obstacles) -> None:
        a = self._a
        obs = np.asarray(obstacles, dtype=float).reshape(-1, 2)[: self.max_obstacles]
        m = obs.shape[0]
        a[0] += 1.0  # odd: writing
        a[1:4] = w
        a[4] = m
        a[5:5 + 2 * m] = obs.ravel()
        a[0] += 1.0  # even: done

    def read(self):
        """(w (3,), obstacles (m, 2)) or None when nothing was written yet or every retry was torn."""
        a = self._a
        for _ in range(READ_RETRIES):
            c0 = a[0]
            if int(c0) % 2:
                self.torn_reads += 1
                continue
            snap = a.copy()
            if a[0] == c0:
                if c0 == 0:
                    return None
                m = int(snap[4])
                return snap[1:4].copy(), snap[5:5 + 2 * m].reshape(m, 2).copy()
            self.torn_reads += 1
        return None

    def close(self) -> None:
        self._a = None
        try:
            self._mm.close()
        except BufferError:
            pass
