"""The beam selection strategy: within 2 % of the exhaustive optimum on recorded states at n = 10."""
import numpy as np
import pytest

from amrd.bench import recorded_states, scaled_build
from amrd.control import select_mode
from amrd.model import mode_table

pytestmark = pytest.mark.xdist_group("test_selection_beam")  # a module-scoped selection: one pytest-xdist worker runs all of them


@pytest.fixture(scope="module")
def n10():
    b = scaled_build(10)
    return b, mode_table(b, "full"), recorded_states(b, controllers=("smooth",), duration=6.0, modes="reduced")


def test_beam_within_2_percent_of_exhaustive(n10):
    b, t, states = n10
    assert len(t) == 2**10 - 11
    for c, p, cur in states[::2]:
        ex = select_mode(b, t, p, current=cur, controller=c, strategy="exhaustive")
        bm = select_mode(b, t, p, current=cur, controller=c, strategy="beam")
        assert not bm.fallback
        assert bm.n_candidates < ex.n_candidates  # does not enumerate the table
        assert bm.J[bm.index] <= ex.J[ex.index] * 1.02
        assert np.isfinite(ex.J[bm.index])  # admissible for the exhaustive selection too


def test_beam_respects_practicality(n10):
    import copy

    from amrd.build.config import parse_build

    b, t, states = n10
    doc = copy.deepcopy(b.raw)
    doc["selection"]["practicality"] = {"max_lifted": 2, "liftable": [2, 3, 4, 5, 6], "max_changed": 2}
    doc["selection"]["strategy"] = "beam"
    b2 = parse_build(doc)
    c, p, cur = states[1]
    s = select_mode(b2, t, p, current=np.zeros(10, bool), controller=c)
    assert s.lifted.sum() <= 2 and not s.lifted[[0, 6, 7, 8, 9]].any()


def test_table_lookup(n10):
    b, t, _ = n10
    idx = np.array([0, 5, 77, len(t) - 1])
    np.testing.assert_array_equal(t.lookup(t.codes[idx]), idx)
    assert t.lookup(np.array([2**10 - 1]))[0] == -1  # all lifted: not admissible, not in the table
