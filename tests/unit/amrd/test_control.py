"""Controllers (17)-(22), eta, kappa, closed-loop convergence, and mode selection (27)-(28)."""
import copy

import numpy as np
import pytest

from amrd import control, model
from amrd.build.config import load_build, parse_build
from amrd.control.trajectory import Arc, Hold, Line, from_spec


def _state(b, rng):
    return rng.normal(size=3) * [0.3, 0.3, 1.0], rng.uniform(-0.6, 0.6, size=b.n)


def _segment_distances(b, w, phi, obs):
    """(k, n) distance of each obstacle centre to each link's centre line joint_i..joint_{i+1}."""
    jp = model.joint_points(b, w, phi)
    a, ab = jp[:-1], jp[1:] - jp[:-1]
    p = obs[:, None, :2]
    t = np.clip(((p - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)


@pytest.mark.parametrize("distance", ["axis", "body"])
def test_eta_matches_finite_differences(any_build, distance, rng):
    b = any_build
    for _ in range(5):
        w, phi = _state(b, rng)
        obs = rng.normal(size=(2, 2)) * 0.5
        V, d_min, eta = control.obstacle_terms(b, w, phi, obs, distance)
        h = 1e-6
        fd = np.zeros(b.n)
        for j in range(b.n):
            dp = np.zeros(b.n)
            dp[j] = h
            fd[j] = (control.cost_V(b, w, phi + dp, obs, distance) - control.cost_V(b, w, phi - dp, obs, distance)) / (2 * h)
        np.testing.assert_allclose(eta[: b.n], fd, rtol=1e-5, atol=1e-6)
        assert np.all(eta[b.n:] == 0)
        if distance == "axis":
            d = np.linalg.norm(model.axis_points(b, w, phi)[None] - obs[:, None], axis=-1)
        else:
            d = _segment_distances(b, w, phi, obs)
        assert V == pytest.approx((1 / d).sum())
        assert d_min == pytest.approx(d.min())


def test_obstacle_distance_follows_the_build(paper):
    """control.obstacle_distance selects d_ik: the paper's build keeps eq (29) on the axis points, a
    build set to body measures to the links; an unknown name is refused by the build file."""
    from amrd.build.config import ConfigError

    w, phi = np.array([0.0, 0.0, 0.0]), np.zeros(paper.n)
    obs = np.array([[0.3, 0.1]])  # 0.1 m beside links 1-2 (the straight body lies along +x from p_h)
    assert paper.control.obstacle_distance == "axis"  # the paper's eq (29): its figures
    assert load_build("snake-n8").control.obstacle_distance == "axis"  # body bent its joints to the limit
    assert load_build("dual-n8").control.obstacle_distance == "body"
    doc = copy.deepcopy(paper.raw)
    del doc["control"]["obstacle_distance"]
    assert parse_build(doc).control.obstacle_distance == "body"  # the default of a build file (docs/hil.md)
    body = paper.with_changes(control={"obstacle_distance": "body"})
    assert control.cost_V(paper, w, phi, obs) == control.cost_V(paper, w, phi, obs, "axis")
    assert control.cost_V(body, w, phi, obs) == control.cost_V(paper, w, phi, obs, "body")
    assert control.cost_V(body, w, phi, obs) > control.cost_V(paper, w, phi, obs)
    with pytest.raises(ConfigError, match="control.obstacle_distance"):
        paper.with_changes(control={"obstacle_distance": "hull"})
    with pytest.raises(ValueError, match="obstacle distance 'hull'"):
        control.cost_V(paper, w, phi, obs, "hull")


def test_body_distance_never_exceeds_axis_distance_equal_on_the_perpendicular(any_build):
    """Seeded random poses and obstacles (with radii): d_ik(body) <= d_ik(axis) for every link and obstacle
    (the axis point is on the link), so V(body) >= V(axis); an obstacle on the perpendicular through
    axis point i has t* = 0 and the same distance to link i either way."""
    from amrd.control.cost import obstacle_distances

    b = any_build
    rng = np.random.default_rng(29)
    N = 400
    w = rng.normal(size=(N, 3)) * [0.5, 0.5, 2.0]
    phi = rng.uniform(-1.2, 1.2, (N, b.n))
    obs = np.concatenate([rng.uniform(-1.5, 1.5, (N, 4, 2)), rng.uniform(0.0, 0.1, (N, 4, 1))], axis=-1)
    d_axis = obstacle_distances(b, w, phi, obs, "axis")[0]
    d_body, t = obstacle_distances(b, w, phi, obs, "body")
    assert (d_body <= d_axis + 1e-15).all()
    assert (d_body < d_axis - 1e-3).mean() > 0.5  # mostly strictly closer: the option changes something
    assert (np.abs(t) <= 1.0).all() and (np.abs(t) == 1.0).any()
    V_axis = control.cost_V(b, w, phi, obs, "axis")
    V_body = control.cost_V(b, w, phi, obs, "body")
    assert (V_body >= V_axis).all()
    i = rng.integers(0, b.n, N)
    rows = np.arange(N)
    th = model.thetas(w, phi)[rows, i]
    p = model.axis_points(b, w, phi)[rows, i]
    side = rng.choice([-1.0, 1.0], N) * rng.uniform(0.0, 0.5, N)
    perp = (p + side[:, None] * model.e_perp(th))[:, None, :]
    d_axis = obstacle_distances(b, w, phi, perp, "axis")[0][rows, 0, i]
    d_body, t = obstacle_distances(b, w, phi, perp, "body")
    assert np.abs(t[rows, 0, i]).max() < 1e-12
    np.testing.assert_allclose(d_body[rows, 0, i], d_axis, rtol=0, atol=1e-12)


def test_projection_is_null_space_of_B_sigma(any_build, rng):
    """B_sigma u_bar_sigma = 0 for every mode, batched over the full table."""
    b = any_build
    t = model.mode_table(b, "full")
    w, phi = _state(b, rng)
    A, B = model.constraint_matrices(b, w, phi)
    eta = rng.normal(size=b.m)
    P = control.null_projection(B[None], t.rows, eta[None])  # (N, m)
    resid = np.einsum("ij,nj->ni", B, P) * t.rows
    assert np.abs(resid).max() < 1e-9
    # a projection: idempotent and equal to the pinv formula for one mode
    i = len(t) // 2
    Bs = B[t.rows[i]]
    np.testing.assert_allclose(P[i], (np.eye(b.m) - np.linalg.pinv(Bs) @ Bs) @ eta, atol=1e-9)
    P2 = control.null_projection(B, t.rows[i], P[i])
    np.testing.assert_allclose(P2, P[i], atol=1e-9)
    # all grounded: no redundancy
    assert np.abs(P[0]).max() < 1e-9


def test_previous_main_is_pinv(paper, rng):
    w, phi = _state(paper, rng)
    A, B = model.constraint_matrices(paper, w, phi)
    rows = model.row_mask(paper, np.isin(np.arange(8), [2, 3]))
    v = rng.normal(size=3)
    u = control.previous_main(B, A, rows, v)
    np.testing.assert_allclose(u, np.linalg.pinv(B[rows]) @ A[rows] @ v, atol=1e-9)


def test_smooth_main_satisfies_every_mode(paper, rng):
    """u_tilde = B^-1 A v satisfies A_sigma v = B_sigma u_tilde in every mode (eq 23)."""
    w, phi = _state(paper, rng)
    A, B = model.constraint_matrices(paper, w, phi)
    v = rng.normal(size=3)
    u = control.smooth_main(paper, A, B, v)
    np.testing.assert_allclose(B @ u, A @ v, atol=1e-10)


def test_kappa_schedule(paper):
    t_k = 3.0
    assert control.kappa(paper, t_k, t_k, "smooth") == pytest.approx(0.0)
    assert control.kappa(paper, t_k + paper.dT, t_k, "smooth") == pytest.approx(0.0, abs=1e-12)
    assert control.kappa(paper, t_k + paper.dT / 2, t_k, "smooth") == pytest.approx(-2.0)
    assert control.kappa(paper, t_k + 0.3, t_k, "previous") == pytest.approx(-1.0)


def test_smooth_input_continuous_across_switch(paper, rng):
    """At t_k the smooth input does not depend on the mode (kappa(t_k) = 0): no jump at switching."""
    w, phi = _state(paper, rng)
    t = model.mode_table(paper, "full")
    obs = np.array([[0.1, 0.2]])
    wd, wdd = Line((0, 0, np.pi), 0, 0.01)(0.0)
    r = control.control_step(paper, "smooth", 5.0, 5.0, w[None], phi[None], t.rows, wd, wdd, obs)
    assert np.ptp(r.u, axis=0).max() < 1e-9
    rp = control.control_step(paper, "previous", 5.0, 5.0, w[None], phi[None], t.rows, wd, wdd, obs)
    assert np.ptp(rp.u, axis=0).max() > 1e-3


def _closed_loop(b, controller, lifted, w0, steps=1500, dt=0.01):
    traj = Line((0.0, 0.0, np.pi), 0.0, 0.02)
    rows = model.row_mask(b, lifted)
    w, phi = np.array(w0, float), np.zeros(b.n)
    obs = np.array([[-0.3, 0.4]])
    for i in range(steps):
        t = i * dt
        wd, wdd = traj(t)
        r = control.control_step(b, controller, t, np.floor(t), w, phi, rows, wd, wdd, obs)
        w = w + dt * r.w_dot
        phi = phi + dt * r.u[: b.n]
    wd, _ = traj(steps * dt)
    return w - wd


@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_closed_loop_converges_from_offset(paper, controller):
    lifted = np.isin(np.arange(8), [3, 4])
    err0 = np.array([0.05, -0.04, 0.2])
    err = _closed_loop(paper, controller, lifted, np.array([0.0, 0.0, np.pi]) + err0)
    # K = I: the error decays like exp(-t); 15 s -> factor 3e-7
    assert np.abs(err).max() < 1e-4
    assert np.abs(err).max() < 1e-2 * np.abs(err0).max()


def test_trajectories_derivatives():
    for tr in (Line((0.1, 0.2, 0.5), 1.0, 0.05), Arc((0.1, 0.2, 0.5), 1.0, 0.05, 0.4), Arc((0, 0, 2.0), 0.0, 0.1, -0.3),
               Hold((1.0, 2.0, 3.0))):
        for t in (1.0, 2.5, 7.0):
            h = 1e-6
            fd = (tr(t + h)[0] - tr(t - h)[0]) / (2 * h)
            np.testing.assert_allclose(tr(t)[1], fd, atol=1e-6)
    # head-first: the paper's w_d moves toward +x with theta_h = pi
    wd, wdd = control.paper_trajectory()(10.0)
    np.testing.assert_allclose(wd, [0.1, 0.0, np.pi], atol=1e-12)
    a = Arc((0, 0, np.pi), 0, 0.1, 0.5)  # travelling +x, turning left -> y grows
    assert a(2.0)[0][1] > 0



def test_trajectory_from_spec_starts_each_type_at_the_given_pose():
    w0 = (0.3, -0.2, 2.0)
    assert from_spec({"type": "line", "speed": 0.05}, w0, 1.5) == Line(w0, 1.5, 0.05)
    assert from_spec({"type": "arc", "speed": 0.05, "radius": -0.4}, w0, 1.5) == Arc(w0, 1.5, 0.05, -0.4)
    assert from_spec({"type": "hold"}, w0) == Hold(w0)
    paper = from_spec({"type": "paper"}, (0.0, 0.0, np.pi))  # at the origin: section 4's w_d itself
    np.testing.assert_allclose(paper(10.0)[0], control.paper_trajectory()(10.0)[0], atol=1e-12)
    np.testing.assert_allclose(from_spec({"type": "paper"}, w0, 1.0)(1.0)[0], w0)  # anchored: no jump at t0
    with pytest.raises(ValueError, match="expected one of"):
        from_spec({"type": "spiral"}, w0)

def _prediction(b, t_k=0.0, obs=((-0.3, -0.1),), vel=((0.0, 0.01),)):
    return control.Prediction(t_k, np.array([0.0, 0.0, np.pi]), np.zeros(b.n), control.paper_trajectory(),
                              np.array(obs, float), np.array(vel, float))


def test_selection_batched_equals_one_by_one(paper):
    t = model.mode_table(paper, "reduced")
    pred = _prediction(paper)
    J, stable, rank, lim = control.predict_costs(paper, t, np.arange(len(t)), pred, "smooth")
    for i in range(len(t)):
        Ji, *_ = control.predict_costs(paper, t, np.array([i]), pred, "smooth")
        assert Ji[0] == pytest.approx(J[i], rel=1e-10)
    sel = control.select_mode(paper, t, pred)
    assert not sel.fallback and sel.index == int(np.argmin(np.where(stable & rank & lim, J, np.inf)))


def test_selection_lifts_near_the_obstacle(paper):
    """With the obstacle close to axis 2, the chosen mode frees the axes nearest to it."""
    t = model.mode_table(paper, "reduced")
    ax = model.axis_points(paper, np.array([0, 0, np.pi]), np.zeros(8))
    pred = _prediction(paper, obs=((ax[3, 0], -0.06),), vel=((0.0, 0.02),))
    sel = control.select_mode(paper, t, pred)
    lifted = np.flatnonzero(sel.lifted)
    assert lifted.size == 2 and abs(lifted.mean() - 3) <= 1.5


def test_selection_fallback_when_nothing_admissible(paper):
    doc = copy.deepcopy(paper.raw)
    doc["selection"]["practicality"]["max_lifted"] = 0
    doc["stability"]["margin_m"] = 0.9  # nothing can be that stable
    b = parse_build(doc)
    sel = control.select_mode(b, model.mode_table(b, "reduced"), _prediction(b))
    assert sel.fallback and sel.index == 0 and not sel.lifted.any()
    assert "no admissible candidate" in sel.reason and "stability" in sel.reason


def test_practicality_rules(paper):
    doc = copy.deepcopy(paper.raw)
    doc["selection"]["practicality"] = {"max_lifted": 3, "liftable": [2, 3, 4, 5, 6, 7], "max_changed": 2}
    b = parse_build(doc)
    t = model.mode_table(b, "full")
    cur = np.zeros(8, bool)
    ok = model.practical(b, t.lifted, cur)
    assert ok[0]
    assert (t.lifted[ok].sum(1) <= 2).all()  # max_changed 2 from all grounded
    assert not t.lifted[ok][:, [0, 7]].any()
    sel = control.select_mode(b, t, _prediction(b), current=cur)
    assert sel.lifted.sum() <= 2 and not sel.lifted[[0, 7]].any()
    assert sel.rejected["practicality"] == int((~ok).sum())


def test_full_table_selection_respects_stability(paper):
    t = model.mode_table(paper, "full")
    pred = _prediction(paper)
    sel = control.select_mode(paper, t, pred)
    assert np.isfinite(sel.J[sel.index])
    assert model.stability_margin(paper, pred.w, pred.phi, sel.lifted) > 0
    assert sel.lifted.sum() <= paper.selection.practicality.max_lifted


def test_obstacle_velocity_estimator():
    from amrd.control.obstacles import VelocityEstimator

    est = VelocityEstimator(tau=0.05)
    v = None
    for k in range(200):
        t = 0.01 * k
        v = est.update(t, np.array([[1.0 + 0.2 * t, -0.5 * t]]))
    np.testing.assert_allclose(v, [[0.2, -0.5]], atol=1e-6)


def test_cost_radius_is_distance_to_the_edge_and_eta_its_gradient():
    """d_i = |p_i - o| - r (eq 29 with the obstacle's edge), and eta = dV/dphi still by finite differences."""
    from amrd.control.cost import obstacle_terms
    from amrd.model.kinematics import axis_points

    b = load_build("paper-n8")
    rng = np.random.default_rng(3)
    w = np.array([0.1, -0.05, 3.0])
    phi = rng.uniform(-0.4, 0.4, b.n)
    obs = np.array([[-0.4, 0.3, 0.05], [-0.9, -0.25, 0.02]])
    V, d_min, eta = obstacle_terms(b, w, phi, obs)
    P = axis_points(b, w, phi)
    d = np.hypot(*(P[None, :, :] - obs[:, None, :2]).transpose(2, 0, 1)) - obs[:, 2:3]
    assert V == pytest.approx((1.0 / d).sum(), rel=1e-12)
    assert d_min == pytest.approx(d.min(), rel=1e-12)
    h = 1e-6
    for j in range(b.n):
        e = np.zeros(b.n)
        e[j] = h
        fd = (obstacle_terms(b, w, phi + e, obs)[0] - obstacle_terms(b, w, phi - e, obs)[0]) / (2 * h)
        assert eta[j] == pytest.approx(fd, rel=1e-5, abs=1e-6)
    V0 = obstacle_terms(b, w, phi, obs[:, :2])[0]
    assert V > V0
