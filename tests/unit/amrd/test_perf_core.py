"""Structural fast paths of the kinematic core against the straightforward formulas (1e-12)."""
import numpy as np
import pytest

from amrd import control, model
from amrd.build.config import load_build
from amrd.model.kinematics import thetas


def _suffix_sums(M: np.ndarray) -> np.ndarray:
    """R[..., i, j] = sum_{s=j}^{i-1} M[..., i, s]  (strictly-lower part, summed from column j on): the
    straightforward form of the sums in eqs (7), (10), (12)."""
    n = M.shape[-1]
    low = np.tril(M, k=-1)
    return np.flip(np.cumsum(np.flip(low, axis=-1), axis=-1), axis=-1) * (np.arange(n)[None, :] <= np.arange(n)[:, None])


def _ref_constraint_matrices(b, w, phi):
    """The direct formulas of docs/design.md §Model (cos/sin of every difference, suffix sums)."""
    n, n_w, l = b.n, b.n_w, b.l
    th = thetas(w, phi)
    th_h = w[..., 2]
    D = th[..., :, None] - th[..., None, :]
    Rc, Rs = _suffix_sums(np.cos(D)), _suffix_sums(np.sin(D))
    lower = np.tril(np.ones((n, n), dtype=bool))
    A = np.empty(w.shape[:-1] + (n + n_w, 3))
    B = np.zeros(w.shape[:-1] + (n + n_w, n + n_w))
    A[..., :n, 0], A[..., :n, 1] = np.sin(th), -np.cos(th)
    A[..., :n, 2] = -l * (1.0 + np.cos(th - th_h[..., None]) + 2.0 * Rc[..., :, 0])
    B[..., :n, :n] = np.where(lower, l + 2.0 * l * Rc, 0.0)
    if n_w:
        j, lw = b.wheel_axis, b.l_w
        thj = th[..., j]
        A[..., n:, 0], A[..., n:, 1] = np.cos(thj), np.sin(thj)
        A[..., n:, 2] = -lw + l * (np.sin(thj - th_h[..., None]) + 2.0 * Rs[..., j, 0])
        B[..., n:, :n] = np.where(lower[j], lw[:, None] - 2.0 * l * Rs[..., j, :], 0.0)
        B[..., n + np.arange(n_w), n + np.arange(n_w)] = -b.r_w
    return A, B


def _ref_hull_margin(points, valid, p, block=200):
    """Support function along the normal of every pair of points (O(K^3)): exact inside. A leading axis
    longer than `block` is taken in blocks of it (the same figures; K^3 temporaries stay in the cache)."""
    if points.ndim == 3 and points.shape[0] > block:
        return np.concatenate([_ref_hull_margin(points[i:i + block], valid[i:i + block], p[i:i + block], block)
                               for i in range(0, points.shape[0], block)])
    a, bb = np.triu_indices(points.shape[-2], 1)
    q = points - p[..., None, :]
    edge = q[..., bb, :] - q[..., a, :]
    length = np.hypot(edge[..., 0], edge[..., 1])
    ok = valid[..., a] & valid[..., bb] & (length > 1e-12)
    nrm = np.stack((-edge[..., 1], edge[..., 0]), axis=-1) / np.where(length > 1e-12, length, 1.0)[..., None]
    proj = np.einsum("...pc,...kc->...pk", nrm, q)
    hi = np.where(valid[..., None, :], proj, -np.inf).max(axis=-1)
    lo = np.where(valid[..., None, :], -proj, -np.inf).max(axis=-1)
    m = np.where(ok, np.minimum(hi, lo), np.inf).min(axis=-1)
    return np.where(np.isfinite(m), m, -np.inf)


@pytest.mark.parametrize("name", ["paper-n8", "snake-n8", "dual-n8"])
def test_constraint_matrices_equal_direct_formula(name, rng):
    b = load_build(name)
    w = rng.normal(size=(200, 3)) * [0.5, 0.5, 2.0]
    phi = rng.uniform(-1.2, 1.2, size=(200, b.n))
    A, B = model.constraint_matrices(b, w, phi)
    A0, B0 = _ref_constraint_matrices(b, w, phi)
    assert np.abs(A - A0).max() < 1e-12 and np.abs(B - B0).max() < 1e-12
    np.testing.assert_array_equal(np.diagonal(B, axis1=-2, axis2=-1), np.broadcast_to(model.b_diagonal(b), (200, b.m)))


@pytest.mark.parametrize("K", [3, 5, 8, 16, 32])
def test_hull_margin_equals_pairwise_support_function(K, rng):
    pts = rng.normal(size=(3000, K, 2))
    valid = rng.random((3000, K)) < 0.75
    p = rng.normal(size=(3000, 2)) * 0.7
    m, m0 = model.hull_margin(pts, valid, p), _ref_hull_margin(pts, valid, p)
    inside = m0 > 0
    assert inside.sum() > 50
    assert np.abs(m[inside] - m0[inside]).max() < 1e-12
    np.testing.assert_array_equal(m > 0, m0 > 0)  # same sign outside / degenerate (values may differ there)


def test_stability_margin_robot_layouts(any_build, rng):
    b = any_build
    t = model.mode_table(b, "full")
    for _ in range(10):
        w = rng.normal(size=3)
        phi = rng.uniform(-0.8, 0.8, b.n) * rng.uniform(0, 1.5)
        m = model.stability_margin(b, w, phi, t.lifted)
        pts = model.contact_points(b, w, phi).reshape(2 * b.n, 2)
        valid = np.repeat(~t.lifted, 2, axis=-1)
        m0 = _ref_hull_margin(np.broadcast_to(pts, (len(t),) + pts.shape), valid,
                              np.broadcast_to(model.cog(b, w, phi), (len(t), 2)))
        assert np.abs(m[m0 > 0] - m0[m0 > 0]).max() < 1e-12
        np.testing.assert_array_equal(m > 0, m0 > 0)


def test_control_step_margin_is_stability_margin(paper, rng):
    t = model.mode_table(paper, "full")
    w, phi = rng.normal(size=(len(t), 3)), rng.uniform(-0.5, 0.5, (len(t), 8))
    wd, wdd = control.paper_trajectory()(1.3)
    r = control.control_step(paper, "smooth", 1.3, 1.0, w, phi, t.rows, wd, wdd, np.array([[0.1, 0.2]]), margin=True)
    # the compiled kernel rounds differently from the numpy definition (ulps); -inf (no polygon) exactly
    np.testing.assert_allclose(r.margin, model.stability_margin(paper, w, phi, t.lifted), rtol=0, atol=1e-12)


def test_projection_and_previous_share_factorisation(paper, rng):
    """control_law('previous') solves the pinv and the projection together: equal to the two separate calls."""
    t = model.mode_table(paper, "full")
    w, phi = rng.normal(size=3), rng.uniform(-0.5, 0.5, 8)
    A, B = model.constraint_matrices(paper, w, phi)
    v, eta = rng.normal(size=3), rng.normal(size=paper.m)
    u = control.control_law(paper, A, B, t.rows, v, eta, -1.0, "previous")
    u0 = control.previous_main(B, A, t.rows, v) - control.null_projection(B, t.rows, eta)
    assert np.abs(u - u0).max() < 1e-12 * max(1.0, np.abs(u0).max())


@pytest.mark.parametrize("name", ["paper-n8", "snake-n8", "dual-n8"])
def test_smooth_law_one_solve_equals_substitution_and_projection(name, rng):
    """control_law('smooth') solves B^{-1} A v and the projection's system in one stacked call: equal to
    smooth_main (forward substitution) + kappa null_projection, for one mode, a mode batch and a pose batch."""
    b = load_build(name)
    t = model.mode_table(b, "full")
    for _ in range(5):
        w, phi = rng.normal(size=3), rng.uniform(-0.6, 0.6, b.n)
        A, B = model.constraint_matrices(b, w, phi)
        v, eta = rng.normal(size=3), rng.normal(size=b.m)
        for rows, AA, BB in ((t.rows[3], A, B), (t.rows, A, B),
                             (t.rows[:5], *model.constraint_matrices(b, w + rng.normal(0, .1, (5, 3)), phi + rng.normal(0, .1, (5, b.n))))):
            u = control.control_law(b, AA, BB, rows, v, eta, -0.7, "smooth")
            u0 = control.smooth_main(b, AA, BB, v) - 0.7 * control.null_projection(BB, rows, eta)
            assert u.shape == u0.shape
            assert np.abs(u - u0).max() < 1e-12 * max(1.0, np.abs(u0).max())


def _ref_points(b, w, phi):
    """Axis points, contacts (axis i at rows 2i (+), 2i+1 (-)) and CoG from the definitions (docs/design.md §Model, §Modes)."""
    l, th = b.l, thetas(w, phi)
    E = np.stack((np.cos(th), np.sin(th)), axis=-1)
    Ep = np.stack((-np.sin(th), np.cos(th)), axis=-1)
    eh = np.stack((np.cos(w[..., 2]), np.sin(w[..., 2])), axis=-1)
    j = w[..., None, :2] + l * eh[..., None, :]
    axes = np.empty(th.shape + (2,))
    for i in range(b.n):
        axes[..., i, :] = j[..., 0, :] + l * E[..., i, :]
        j = axes[..., i: i + 1, :] + l * E[..., i: i + 1, :]
    cont = np.stack((axes + 0.5 * b.tread * Ep, axes - 0.5 * b.tread * Ep), axis=-2).reshape(th.shape[:-1] + (2 * b.n, 2))
    seg = (b.seg_mass[:, None] * (axes - b.cog_offset * E)).sum(-2)
    cog = (b.head_mass * (w[..., :2] + 0.5 * l * eh) + seg) / (b.head_mass + b.seg_mass.sum())
    return axes, cont, cog


def _ref_obstacle_terms(b, w, phi, obs):
    """V, d_min, eta by the chain rule written out: dp_i/dtheta_s = 2l e_perp(theta_s) (s < i), l e_perp (s = i)."""
    axes = _ref_points(b, w, phi)[0]
    th = thetas(w, phi)
    diff = axes[..., None, :, :] - obs[:, None, :]
    d = np.maximum(np.hypot(diff[..., 0], diff[..., 1]), control.cost.D_FLOOR)
    g = -(diff / d[..., None] ** 3).sum(-3)  # dV/dp_i
    ep = np.stack((-np.sin(th), np.cos(th)), axis=-1)
    dth = np.zeros(th.shape)
    for s in range(b.n):
        for i in range(s, b.n):
            dth[..., s] += (1.0 if i == s else 2.0) * b.l * (ep[..., s, :] * g[..., i, :]).sum(-1)
    eta = np.zeros(th.shape[:-1] + (b.m,))
    for jj in range(b.n):
        eta[..., jj] = dth[..., jj:].sum(-1)
    return (1.0 / d).sum((-1, -2)), d.min((-1, -2)), eta


@pytest.mark.parametrize("name", ["paper-n8", "snake-n8", "dual-n8"])
def test_frame_points_equal_definitions(name, rng):
    """frame(): the one matrix product gives the axis points, contacts and CoG of the definitions (1e-12)."""
    b = load_build(name)
    w = rng.normal(size=(100, 3)) * [0.5, 0.5, 2.0]
    phi = rng.uniform(-1.2, 1.2, size=(100, b.n))
    axes, cont, cog = _ref_points(b, w, phi)
    f = model.kinematics.frame(b, w, phi)
    assert np.abs(f.axes - axes).max() < 1e-12
    assert np.abs(model.kinematics.contact_points_f(b, f) - cont).max() < 1e-12
    assert np.abs(model.stability.cog_f(b, w, f) - cog).max() < 1e-12
    P = np.cumsum(f.E[..., 1:, :], axis=-2) - f.E[..., 1:, :]
    assert np.abs(f.P - P).max() < 1e-12
    for i in (0, 7):  # one pose against the batch
        fi = model.kinematics.frame(b, w[i], phi[i])
        assert np.abs(fi.L - f.L[i]).max() < 1e-12


@pytest.mark.parametrize("name", ["paper-n8", "dual-n8"])
def test_obstacle_terms_equal_chain_rule(name, rng):
    b = load_build(name)
    w = rng.normal(size=(50, 3)) * [0.3, 0.3, 2.0]
    phi = rng.uniform(-1.0, 1.0, size=(50, b.n))
    for k in (0, 1, 3):
        obs = rng.normal(size=(k, 2)) * 0.5
        V, dm, eta = control.obstacle_terms(b, w, phi, obs, "axis")  # the reference is eq (29)'s
        if k == 0:
            assert (V == 0).all() and np.isinf(dm).all() and (eta == 0).all()
            continue
        V0, dm0, eta0 = _ref_obstacle_terms(b, w, phi, obs)
        assert np.abs(V - V0).max() < 1e-12 * max(1.0, np.abs(V0).max())
        assert np.abs(dm - dm0).max() < 1e-15
        assert np.abs(eta - eta0).max() < 1e-12 * max(1.0, np.abs(eta0).max())


@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_control_step_w_dot_equals_head_velocity(controller, paper, rng):
    """control_step's w_dot ((G3 + eps I) w_dot = G3 v, in the law's stacked solve for smooth) equals
    head_velocity(A, B, rows, u) on non-degenerate modes, single pose and (N, ...) batches alike."""
    t = model.mode_table(paper, "full")
    wd, wdd = control.paper_trajectory()(1.3)
    obs = np.array([[0.1, 0.2]])
    for tt in (1.3, 1.0):  # kappa != 0 and kappa = 0 (smooth)
        w, phi = rng.normal(size=(len(t), 3)) * [0.2, 0.2, 1.0], rng.uniform(-0.5, 0.5, (len(t), 8))
        r = control.control_step(paper, controller, tt, 1.0, w, phi, t.rows, wd, wdd, obs, margin=True)
        A, B = model.constraint_matrices(paper, w, phi)
        w0 = control.head_velocity(A, B, t.rows, r.u)
        ok = r.s > 1e-2
        assert ok.sum() > 100
        scale = np.abs(w0[ok]).max(-1, keepdims=True) + 1.0
        assert (np.abs(r.w_dot[ok] - w0[ok]) / scale).max() < 1e-12
        for i in np.flatnonzero(ok)[:5]:  # batch size 1 gives the batch's answer
            ri = control.control_step(paper, controller, tt, 1.0, w[i], phi[i], t.rows[i], wd, wdd, obs, margin=True)
            for a in ("u", "w_dot", "s", "V", "d_min", "margin"):
                x, y = getattr(ri, a), getattr(r, a)[i]
                # the pose's products round differently as a vector and as a batch (ulps); the previous
                # law's Gram solve amplifies that by its condition number
                tol = 1e-10 if (a == "u" and controller == "previous") else 1e-12
                assert np.abs(x - y).max() <= tol * max(1.0, np.abs(y).max()), a
