"""Lateral slip of the grounded wheels split into lift-transition windows and the rest of a run.

The controller switches its constraint rows A_sigma (eq 15) at t_k at once, while the plant's pitch servo
takes `pitch_transition_s` to lift or lower an axis. A tick belongs to a transition window when any axis
was lifting or lowering during it (the plant's truth), or when it lies within one transition time after a
tick at which the commanded lifted set changed. The per-tick slip samples come from
`Plant.take_slip_sample` (lateral and total ground speed of every contact with grip >= 0.5).
"""
from __future__ import annotations

import numpy as np


def transition_mask(t, lifted_cmd, in_transition, transition_s: float) -> np.ndarray:
    """(T,) bool: the ticks in a transition window.

    t (T,) tick times [s]; lifted_cmd (T, n) bool, the commanded lifted set of each tick (all grounded
    before the first); in_transition (T,) bool, some axis lifting or lowering during the tick.
    """
    t = np.asarray(t, dtype=float)
    mask = np.asarray(in_transition, dtype=bool).copy()
    lc = np.asarray(lifted_cmd, dtype=bool)
    if t.size == 0:
        return mask
    prev = np.vstack((np.zeros((1, lc.shape[1]), dtype=bool), lc[:-1]))
    for tc in t[(lc != prev).any(axis=1)]:
        mask |= (t >= tc - 1e-9) & (t <= tc + transition_s + 1e-9)
    return mask


def _window(lateral_m, travel_m, speed_max, sel, dt: float) -> dict:
    lat = float(np.sum(lateral_m[sel]))
    travel = float(np.sum(travel_m[sel]))
    return {
        "lateral_slip_ratio": lat / travel if travel > 0 else 0.0,
        "lateral_slip_speed_max": float(np.max(speed_max[sel])) if sel.any() else 0.0,
        "lateral_m": lat,
        "wheel_travel_m": travel,
        "time_s": float(np.count_nonzero(sel)) * dt,
    }


def split_slip(lateral_m, travel_m, speed_max, mask, dt: float) -> dict:
    """{"transition": {...}, "steady": {...}}: lateral slip ratio (lateral slip distance / wheel travel),
    max lateral slip speed [m/s], the two distances [m] and the time [s] of each part of the run."""
    lateral_m, travel_m, speed_max = (np.asarray(a, dtype=float) for a in (lateral_m, travel_m, speed_max))
    mask = np.asarray(mask, dtype=bool)
    return {"transition": _window(lateral_m, travel_m, speed_max, mask, dt),
            "steady": _window(lateral_m, travel_m, speed_max, ~mask, dt)}
