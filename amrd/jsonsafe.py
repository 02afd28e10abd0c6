"""JSON-ready copies of documents holding numpy values: numpy scalars and arrays become Python numbers and
lists, tuples become lists, non-finite floats become null (JSON has no NaN), dict keys become strings."""
from __future__ import annotations

import math

import numpy as np


def json_safe(o):
    """A copy of `o` that `json.dumps` writes as standard JSON."""
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, (np.floating, float)):
        x = float(o)
        return x if math.isfinite(x) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return json_safe(o.tolist())
    return o
