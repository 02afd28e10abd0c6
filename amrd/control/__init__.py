"""Controllers (eqs 17-22), the sub-task cost and eta, trajectories, and mode selection (27)-(28).

The names below are loaded on first use (PEP 562): a program that needs only a trajectory (amrctl, the
payloads' checks) does not pay for the compiled control kernel (numba) it never calls.
"""
from __future__ import annotations

import importlib

_WHERE = {
    "cost_V": "cost", "obstacle_terms": "cost",
    "control_law": "inputs", "head_velocity": "inputs", "kappa": "inputs", "main_task_v": "inputs",
    "null_projection": "inputs", "previous_main": "inputs", "smooth_main": "inputs", "wrap": "inputs",
    "Prediction": "selection", "Selection": "selection", "predict_costs": "selection", "select_mode": "selection",
    "StepResult": "step", "control_step": "step",
    "Arc": "trajectory", "Hold": "trajectory", "Line": "trajectory", "paper_trajectory": "trajectory",
}

__all__ = list(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'amrd.control' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"amrd.control.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
