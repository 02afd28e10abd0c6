"""The support's compiled arithmetic (hil.world.support_kernel) against its numpy / Python reference
(hil.world.support, the plant's contact points and centre of mass): equal bit for bit over random shapes."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amrd.build.config import load_build

pytestmark = pytest.mark.hil

pytest.importorskip("pymunk")

from hil.world import support as S  # noqa: E402
from hil.world import support_kernel as SK  # noqa: E402
from hil.world.plant import Plant  # noqa: E402

SEEDS = st.integers(0, 2**32 - 1)


def bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=float).tobytes()


def random_points(rng, K: int) -> np.ndarray:
    """K contacts around a chain-sized patch, some duplicated and some collinear (the hull's edge cases)."""
    pts = rng.normal(0.0, 0.3, size=(K, 2)) + rng.normal(0.0, 5.0, size=2)
    if K > 3 and rng.random() < 0.3:
        pts[rng.integers(K)] = pts[rng.integers(K)]  # a duplicate
    if K > 4 and rng.random() < 0.3:
        a, b = pts[0], pts[1]
        pts[2] = a + rng.random() * (b - a)  # a point on a segment between two others
    if rng.random() < 0.2:
        pts[:, 1] = pts[0, 1]  # all on one line
    return pts


@settings(max_examples=150, deadline=None)
@given(SEEDS)
def test_loads_and_margin_equal_the_reference(seed):
    rng = np.random.default_rng(seed)
    K = int(rng.integers(1, 33))
    pts = random_points(rng, K)
    k = rng.uniform(0.0, 1.0, K) * (rng.random(K) > 0.25)  # some contacts carry nothing (k = 0)
    g = pts[rng.integers(K)] + rng.normal(0.0, 0.2, 2)  # near the contacts: inside, at an edge, or outside
    weight = float(rng.uniform(1.0, 100.0))
    rows = np.empty((K, 3))
    rows[:, 0] = 1.0
    rows[:, 1:] = pts - g
    assert bits(SK.contact_loads_rows(rows, k, weight)) == bits(S.contact_loads(pts, k, g, weight))
    use = k > 0.0
    Ao, B = SK.active_rows(rows, k, use)
    assert Ao.flags.c_contiguous and B.flags.c_contiguous
    assert bits(Ao) == bits(rows[use]) and bits(B) == bits(rows[use] * k[use, None])
    m = SK.margin_inside(pts, use, float(g[0]), float(g[1]))
    ref = S.support_margin(pts[use], g)
    if math.isnan(m):
        assert not ref > 0.0 or len(S.hull_list(pts[use])) < 3
    else:
        assert bits(m) == bits(ref)


def test_the_kernel_answers_inside_the_hull_and_leaves_the_rest_to_the_reference():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.0]])
    use = np.ones(5, dtype=bool)
    assert SK.margin_inside(square, use, 0.5, 0.25) == S.support_margin(square, (0.5, 0.25)) == 0.25
    assert math.isnan(SK.margin_inside(square, use, 2.0, 0.5))  # outside
    assert math.isnan(SK.margin_inside(square[:2], use[:2], 0.5, 0.0))  # a segment


@pytest.fixture(scope="module")
def plant():
    return Plant(load_build("paper-n8"))


@settings(max_examples=60, deadline=None)
@given(SEEDS)
def test_shape_equals_the_plants_contact_points_and_centre_of_mass(plant, seed):
    rng = np.random.default_rng(seed)
    l = plant.build.l
    w = np.array([rng.normal(0.0, 3.0), rng.normal(0.0, 3.0), rng.uniform(-math.pi, math.pi)])
    _, axes, th = S.chain_poses(l, w, rng.uniform(-1.0, 1.0, plant.n))
    plant.head.position, plant.head.angle = (float(w[0]), float(w[1])), float(w[2])
    for body, (x, y), a in zip(plant.links, axes.tolist(), th.tolist()):
        body.position, body.angle = (x, y), a
    plant._poses = plant.wheel_room.poses()
    pts, com, rows = plant._shape()
    assert bits(pts) == bits(plant.contact_points())
    assert bits(com) == bits(plant.centre_of_mass())
    assert bits(rows[:, 1:]) == bits(plant.contact_points() - plant.centre_of_mass())
    assert (rows[:, 0] == 1.0).all()


@settings(max_examples=100, deadline=None)
@given(SEEDS, st.sampled_from([3, 2, 1, 0]))
def test_lstsq3_is_numpys_lstsq_also_of_a_singular_matrix(seed, rank):
    rng = np.random.default_rng(seed)
    U = rng.normal(size=(3, rank))
    M = U @ U.T + (rng.normal(size=(3, 3)) if rank == 3 and rng.random() < 0.5 else 0.0)
    rhs = rng.normal(size=3)
    assert bits(SK.lstsq3(M, rhs)) == bits(np.linalg.lstsq(M, rhs, rcond=1e-12)[0])


@settings(max_examples=40, deadline=None)
@given(SEEDS)
def test_clearance_equals_the_numpy_one_over_the_segments(seed):
    from hil.world.plant import ObstacleSpec, PlantParams

    rng = np.random.default_rng(seed)
    b = load_build("paper-n8")
    w = np.array([rng.normal(0.0, 1.0), rng.normal(0.0, 1.0), rng.uniform(-math.pi, math.pi)])
    obstacles = [ObstacleSpec(f"o{i}", tuple(rng.normal(0.0, 1.0, 2).tolist()), radius=float(rng.uniform(0.01, 0.3)))
                 for i in range(int(rng.integers(1, 4)))]
    p = Plant(b, PlantParams(link_radius_m=float(rng.choice([0.0, 0.02]))), w0=w,
              phi0=rng.uniform(-1.0, 1.0, b.n), obstacles=obstacles)
    assert bits(p.clearance()) == bits(p.clearance_numpy())
