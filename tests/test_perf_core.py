"""Structural fast paths of the kinematic core against the straightforward formulas (1e-12), the bench smoke run."""
import json
import subprocess
import sys

import numpy as np
import pytest

from amrd import control, model
from amrd.config import load_build
from amrd.model.kinematics import _suffix_sums, thetas


def _ref_constraint_matrices(b, w, phi):
    """The direct formulas of DESIGN.md §1 (cos/sin of every difference, suffix sums)."""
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


def _ref_hull_margin(points, valid, p):
    """Support function along the normal of every pair of points (O(K^3)): exact inside."""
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
    np.testing.assert_array_equal(r.margin, model.stability_margin(paper, w, phi, t.lifted))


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


@pytest.mark.slow
def test_bench_smoke():
    r = subprocess.run([sys.executable, "-m", "amrd.cli", "bench", "--quick", "--json", "--skip-loop"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    for k in ("tick_us", "select_ms", "beam", "loop", "pose_to_can_us", "checks"):
        assert k in doc
    assert {"n4", "n8", "n12", "n16", "ratio_n16_n8"} <= set(doc["tick_us"])
    assert {"reduced", "full", "agreement"} <= set(doc["select_ms"])
