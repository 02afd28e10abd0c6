"""The model: the physical finite-difference check of docs/design.md §Model, B's structure, modes, stability, singularity."""
import numpy as np
import pytest

from amrd import model
from amrd.build.config import load_build


def _random_state(b, rng, batch=()):
    w = rng.normal(size=batch + (3,)) * [0.5, 0.5, 2.0]
    phi = rng.uniform(-0.8, 0.8, size=batch + (b.n,))
    return w, phi


def test_physical_finite_difference(any_build, rng):
    """A w_dot - B u equals the side slip of every axis and the rolling residual of every active wheel."""
    b = any_build
    for _ in range(20):
        w, phi = _random_state(b, rng)
        wd = rng.normal(size=3)
        u = rng.normal(size=b.m)
        h = 1e-6
        fk_axes = lambda s: model.axis_points(b, w + s * wd, phi + s * u[: b.n])
        fk_wheels = lambda s: model.wheel_points(b, w + s * wd, phi + s * u[: b.n])
        pd = (fk_axes(h) - fk_axes(-h)) / (2 * h)
        th = model.thetas(w, phi)
        slip = pd[:, 0] * np.sin(th) - pd[:, 1] * np.cos(th)
        expected = [slip]
        if b.n_w:
            qd = (fk_wheels(h) - fk_wheels(-h)) / (2 * h)
            roll = (qd * model.e(th[b.wheel_axis])).sum(-1) + b.r_w * u[b.n:]
            expected.append(roll)
        A, B = model.constraint_matrices(b, w, phi)
        np.testing.assert_allclose(A @ wd - B @ u, np.concatenate(expected), atol=1e-7)


def test_paper_eq10_as_printed_fails_the_physical_check(paper, rng):
    """docs/design.md §Model: the paper's eq (10) has a spurious `1 +`; the physical check must catch it."""
    w, phi = _random_state(paper, rng)
    A, _ = model.constraint_matrices(paper, w, phi)
    A_paper = A.copy()
    A_paper[paper.n:, 2] += paper.l  # l{1 + sin(...) + ...}
    assert not np.allclose(A_paper, A)
    # straight body rotating rigidly about the head: rolling speed must be -l_wk theta_h_dot
    w0, phi0 = np.array([0.0, 0.0, 0.3]), np.zeros(paper.n)
    A0, _ = model.constraint_matrices(paper, w0, phi0)
    np.testing.assert_allclose(A0[paper.n:, 2], -paper.l_w, atol=1e-12)


def test_batched_matches_single(any_build, rng):
    b = any_build
    w, phi = _random_state(b, rng, batch=(4, 5))
    A, B = model.constraint_matrices(b, w, phi)
    assert A.shape == (4, 5, b.m, 3) and B.shape == (4, 5, b.m, b.m)
    A1, B1 = model.constraint_matrices(b, w[2, 3], phi[2, 3])
    np.testing.assert_allclose(A[2, 3], A1)
    np.testing.assert_allclose(B[2, 3], B1)


def test_B_lower_triangular_constant_diagonal(any_build, rng):
    b = any_build
    w, phi = _random_state(b, rng, batch=(10,))
    _, B = model.constraint_matrices(b, w, phi)
    assert np.all(np.triu(B, 1) == 0)
    np.testing.assert_array_equal(np.diagonal(B, axis1=-2, axis2=-1), np.broadcast_to(model.b_diagonal(b), (10, b.m)))
    y = rng.normal(size=(10, b.m))
    np.testing.assert_allclose(model.solve_B(b, B, y), np.linalg.solve(B, y[..., None])[..., 0], atol=1e-9)


@pytest.mark.parametrize("name,count", [("paper-n8", 247), ("dual-n8", 255), ("snake-n8", 219)])
def test_mode_counts(name, count):
    b = load_build(name)
    modes = model.enumerate_modes(b)
    assert len(modes) == count
    assert not modes[0].any(), "mode 0 is all grounded"
    assert len({tuple(m) for m in modes}) == count
    assert (model.n_rows(b, modes) >= 3).all()


def test_mode_count_formulas_other_n():
    from amrd.build.config import parse_build

    for n in (4, 5, 6):
        doc = load_build("paper-n8").raw
        import copy

        d = copy.deepcopy(doc)
        d["geometry"]["n"] = n
        d["geometry"]["active_wheels"] = [{"axis": i + 1, "l_w": 0.05 * (-1) ** i} for i in range(n)]
        d["can"]["node_ids"] = None
        assert len(model.enumerate_modes(parse_build(d))) == 2**n - (n + 1)  # eq (25)


def test_reduced_table_and_row_masks(paper):
    t = model.mode_table(paper, "reduced")
    assert len(t) == 8
    assert not t.lifted[0].any()
    lifted_sets = {tuple(np.flatnonzero(r)) for r in t.lifted[1:]}
    assert lifted_sets == {(i, i + 1) for i in range(7)}
    i = t.index_of(np.isin(np.arange(8), [2, 3]))
    rows = t.rows[i]
    assert not rows[2] and not rows[3] and not rows[8 + 2] and not rows[8 + 3] and rows.sum() == 12
    assert t.label(i) == "lift{3,4}"


def test_singularity_measure(paper, rng):
    w, phi = _random_state(paper, rng)
    A, _ = model.constraint_matrices(paper, w, phi)
    rows = np.ones(paper.m, dtype=bool)
    sv = np.linalg.svd(A, compute_uv=False)
    assert model.singularity(A, rows) == pytest.approx(sv[-1] / sv[0], rel=1e-9)
    # masked rows are removed, not zeroed in effect
    mask = model.row_mask(paper, np.isin(np.arange(8), [0, 1, 2]))
    sv2 = np.linalg.svd(A[mask], compute_uv=False)
    assert model.singularity(A, mask) == pytest.approx(sv2[-1] / sv2[0], rel=1e-9)
    # rank deficient: only two rows left
    few = np.zeros(paper.m, dtype=bool)
    few[:2] = True
    assert model.singularity(A, few) < 1e-7


def test_hull_margin_square():
    pts = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    valid = np.ones(5, bool)
    assert model.hull_margin(pts, valid, np.array([0.5, 0.5])) == pytest.approx(0.5)
    assert model.hull_margin(pts, valid, np.array([0.2, 0.5])) == pytest.approx(0.2)
    assert model.hull_margin(pts, valid, np.array([1.5, 0.5])) < 0
    valid[2] = False  # triangle (0,0),(1,0),(0,1) (+ interior point)
    assert model.hull_margin(pts, valid, np.array([0.6, 0.6])) < 0
    # two points only: a segment has no interior
    assert model.hull_margin(pts[:2], np.ones(2, bool), np.array([0.5, 0.0])) <= 0


def test_static_stability(paper):
    w = np.array([0.0, 0.0, np.pi])
    phi = np.zeros(8)
    grounded = np.zeros(8, bool)
    assert model.stability_margin(paper, w, phi, grounded) == pytest.approx(paper.tread / 2)
    assert model.is_stable(paper, w, phi, grounded)
    # keep only the two tail axes: the CoG (near the middle) is outside their support
    lifted = np.ones(8, bool)
    lifted[[6, 7]] = False
    assert model.stability_margin(paper, w, phi, lifted) < 0
    assert not model.is_stable(paper, w, phi, lifted)
    # batched over modes
    t = model.mode_table(paper, "full")
    m = model.stability_margin(paper, w, phi, t.lifted)
    assert m.shape == (247,)
    assert m[0] == pytest.approx(paper.tread / 2)


def test_cog_of_straight_body(paper):
    w = np.array([0.0, 0.0, 0.0])
    c = model.cog(paper, w, np.zeros(8))
    ax = model.axis_points(paper, w, np.zeros(8))
    expected = (paper.head_mass * 0.5 * paper.l + paper.seg_mass @ ax[:, 0]) / (paper.head_mass + paper.seg_mass.sum())
    assert c == pytest.approx([expected, 0.0])


def test_mode_table_is_read_only_and_names_each_mode_once():
    from amrd.model.modes import mode_table

    b = load_build("paper-n8")
    tab = mode_table(b, "reduced")
    for a in (tab.lifted, tab.rows, tab.lifted[3]):
        assert not a.flags.writeable
    with pytest.raises(ValueError):
        tab.lifted[0, 0] = True
    for i in range(len(tab)):
        ax = [j + 1 for j in range(b.n) if tab.lifted[i, j]]
        assert tab.label(i) == ("grounded" if not ax else "lift{" + ",".join(map(str, ax)) + "}")
        assert tab.label(np.int64(i)) is tab.label(i)  # made once, the same for a numpy index
