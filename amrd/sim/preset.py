"""The paper's own settings for a simulation (section 4): schema maxima for the rates, every mode allowed,
selection at each 10 ms step, no stability margin. A build with these reproduces the paper's figures.

Its own module so that the command line can offer it without loading the simulator.
"""

# `amrd sim --paper`: the paper's section 4 as it is written, beside the robot-safe default. The paper selects
# at every t_k from the state at t_k (t_0 included) among all N_m = 2^n - (n + 1) modes (eq 25), with no
# bound on the joint rates or on the lifted set, CoG inside the support polygon as the stability constraint
# (margin 0) and pitch joints that switch at once (its section 3.1). The prediction step is one control period.
PAPER_PRESET = {
    "limits": {"joint_rate": 50.0, "wheel_rate": 500.0, "pitch_transition_s": 0.01},  # the schema's maxima
    "control": {"lift_sequence": "at_switch"},
    "modes": {"table": "full"},
    "selection": {"prediction_dt": 0.01, "practicality": {"max_lifted": None, "liftable": None, "max_changed": None}},
    "stability": {"margin_m": 0.0, "selection_cushion_m": 0.0},
}
