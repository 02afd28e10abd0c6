"""Pitch commands around a switching time t_k: when each axis is told to lift or lower.

The controller replaces its constraint rows A_sigma, B_sigma (eq 15) at t_k at once, while a pitch servo
takes T_p = `limits.pitch_transition_s` to lift or lower an axis (its grip fades linearly; it counts as
support while the grip is >= 1/2). A policy decides, per tick of the period that ends at t_k, which axes
are commanded lifted, from the mode in force (`lifted_now`) and the mode selected for t_k (`lifted_next`,
known once the selection submitted at t_k - realtime.selection_lead_s has returned):

  at_switch     lifted_now until t_k: the rows and the pitch switch together, so the physical support
                lags the rows by T_p / 2
  centred       every axis that changes is commanded at t_k - T_p / 2, so that its grip crosses 1/2 at
                t_k: the support changes when the rows do (the recommended policy, docs/hil.md
                "Lift transitions")
  ground_early  an axis grounded in the next mode starts lowering at t_k - T_p (fully grounded when its
                rows enter A_sigma); lifting waits for t_k
  lift_early    an axis lifted in the next mode starts lifting at t_k - T_p, while its rows are still in
                A_sigma; lowering waits for t_k (leaves both modes' lifted axes up at once)
  early         both at t_k - T_p

Before the next mode is known (`lifted_next` None) every policy keeps `lifted_now`; from t_k on the
caller passes the new mode as `lifted_now`. Pure: a function of its arguments.
"""
from __future__ import annotations

import numpy as np

POLICIES = ("at_switch", "centred", "ground_early", "lift_early", "early")


def lead_time(policy: str, transition_s: float) -> float:
    """How long before t_k the policy moves the axes that change [s]."""
    if policy not in POLICIES:
        raise ValueError(f"lift sequence policy: got {policy!r}, expected one of {', '.join(POLICIES)}")
    return {"at_switch": 0.0, "centred": 0.5 * transition_s}.get(policy, transition_s)


def pitch_commands(lifted_now, lifted_next, t: float, t_k: float, transition_s: float,
                   policy: str = "centred") -> np.ndarray:
    """Lift requests (n,) bool for the tick at time t of the period that ends at the switching time t_k.

    lifted_now (n,) bool: the mode whose rows are in use; lifted_next (n,) bool or None (not selected yet):
    the mode from t_k on; transition_s: the pitch transition time T_p [s].
    """
    lead = lead_time(policy, transition_s)
    now = np.asarray(lifted_now, dtype=bool)
    if lifted_next is None or lead <= 0.0 or t < t_k - lead - 1e-9 or t >= t_k:
        return now.copy()
    return window_commands(now, lifted_next, policy)


def window_commands(lifted_now, lifted_next, policy: str = "centred") -> np.ndarray:
    """The lift requests (n,) bool on every tick of the window [t_k - lead_time, t_k) once the next mode is known:
    a function of the two modes and the policy only (pitch_commands inside its window)."""
    now = np.asarray(lifted_now, dtype=bool)
    nxt = np.asarray(lifted_next, dtype=bool)
    if now.shape != nxt.shape:
        raise ValueError(f"lift sequence: lifted_now has {now.shape[0]} axes, lifted_next {nxt.shape[0]}")
    if policy == "ground_early":
        return now & nxt  # lowered early: lifted now, grounded next
    if policy == "lift_early":
        return now | nxt  # lifted early: grounded now, lifted next
    return nxt.copy()
