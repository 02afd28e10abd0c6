"""Obstacle prediction: constant-velocity extrapolation of measured obstacle positions."""
from __future__ import annotations

import numpy as np


def predict(pos: np.ndarray, vel: np.ndarray, dt) -> np.ndarray:
    """pos, vel (k, 2); dt scalar or (T,) -> (k, 2) or (T, k, 2)."""
    dt = np.asarray(dt, dtype=float)
    return pos + vel * dt[..., None, None] if dt.ndim else pos + vel * dt


class VelocityEstimator:
    """Per-obstacle velocity from successive measurements (first-order low-pass on finite differences).

    update(t, positions (k,2)) -> velocities (k,2). A change in the number of obstacles resets it.
    """

    def __init__(self, tau: float = 0.3):
        self.tau = tau
        self._t = None
        self._p = None
        self._v = None

    def update(self, t: float, pos: np.ndarray) -> np.ndarray:
        pos = np.asarray(pos, dtype=float).reshape(-1, 2)
        if self._p is None or self._p.shape != pos.shape or t <= self._t:
            if self._p is None or self._p.shape != pos.shape:
                self._v = np.zeros_like(pos)
            self._t, self._p = t, pos.copy()
            return self._v.copy()
        dt = t - self._t
        raw = (pos - self._p) / dt
        a = dt / (self.tau + dt)
        self._v = self._v + a * (raw - self._v)
        self._t, self._p = t, pos.copy()
        return self._v.copy()

    @property
    def velocity(self) -> np.ndarray:
        return np.zeros((0, 2)) if self._v is None else self._v.copy()
