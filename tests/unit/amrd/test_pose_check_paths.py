"""The pose plausibility check gives the same verdict for a pose of three plain numbers (the mocap's JSON,
checked without numpy) as for the same pose as a numpy array (numpy's reading), over random sequences."""
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from amrd.runtime.safety import PoseGuard

coord = st.one_of(st.floats(-3.0, 3.0), st.integers(-3, 3), st.sampled_from([math.inf, -math.inf, math.nan]),
                  st.floats(allow_nan=False, allow_infinity=False, width=64))
angle = st.one_of(st.floats(-10.0, 10.0), st.sampled_from([math.pi, -math.pi, 2 * math.pi, 0.0, -0.0]))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.tuples(coord, coord, st.one_of(angle, coord)), st.booleans(), st.booleans()),
                min_size=1, max_size=8))
def test_plain_pose_and_array_pose_get_the_same_verdicts(seq):
    plain, arr = PoseGuard(0.1, 0.3, 0.2), PoseGuard(0.1, 0.3, 0.2)
    for k, (w, take, rebase) in enumerate(seq):
        if rebase:
            plain.rebase()
            arr.rebase()
        a, b = plain.check(list(w)), arr.check(np.array(w, dtype=float))
        assert (a.ok, a.reason) == (b.ok, b.reason), (w, a, b)
        if a.ok and take:
            plain.accept(list(w), 0.01 * k, k)
            arr.accept(np.array(w, dtype=float), 0.01 * k, k)
