"""Controllers (eqs 17-22), the sub-task cost and eta, trajectories, and mode selection (27)-(28)."""
from .cost import cost_V, obstacle_terms
from .inputs import control_law, head_velocity, kappa, main_task_v, null_projection, previous_main, smooth_main, wrap
from .selection import Prediction, Selection, predict_costs, select_mode
from .step import StepResult, control_step
from .trajectory import Arc, Hold, Line, paper_trajectory

__all__ = [
    "cost_V", "obstacle_terms", "control_law", "head_velocity", "kappa", "main_task_v", "null_projection",
    "previous_main", "smooth_main", "wrap", "Prediction", "Selection", "predict_costs", "select_mode",
    "StepResult", "control_step", "Arc", "Hold", "Line", "paper_trajectory",
]
