"""Controllers (eqs 17-22), the sub-task cost and eta, trajectories, and mode selection (27)-(28)."""
from amrd.control.cost import cost_V, obstacle_terms
from amrd.control.inputs import control_law, head_velocity, kappa, main_task_v, null_projection, previous_main, smooth_main, wrap
from amrd.control.selection import Prediction, Selection, predict_costs, select_mode
from amrd.control.step import StepResult, control_step
from amrd.control.trajectory import Arc, Hold, Line, paper_trajectory

__all__ = [
    "cost_V", "obstacle_terms", "control_law", "head_velocity", "kappa", "main_task_v", "null_projection",
    "previous_main", "smooth_main", "wrap", "Prediction", "Selection", "predict_costs", "select_mode",
    "StepResult", "control_step", "Arc", "Hold", "Line", "paper_trajectory",
]
