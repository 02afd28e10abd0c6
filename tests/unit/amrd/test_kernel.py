"""The compiled control step (amrd.control.kernel) against the numpy definitions (control_step_numpy)."""
import warnings

import numpy as np
import pytest

from amrd import control, model
from amrd.build.config import load_build
from amrd.control import step as S

pytestmark = pytest.mark.skipif(S.KERNEL != "numba", reason="AMRD_KERNEL=numpy: the compiled kernel is not loaded")

FIELDS = ("u", "w_dot", "s", "V", "d_min", "margin")


def _close(a, b, tol):
    """Equal to tol relative to max(1, |b|), inf and nan where b has them."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    fin = np.isfinite(b)
    np.testing.assert_array_equal(a[~fin], b[~fin])
    assert (np.abs(a[fin] - b[fin]) <= tol * np.maximum(1.0, np.abs(b[fin]))).all(), np.abs(a[fin] - b[fin]).max()


def _poses(b, rng, N):
    w = rng.normal(size=(N, 3)) * [0.5, 0.5, 2.0]
    phi = rng.uniform(-0.6, 0.6, (N, b.n))
    return w, phi


@pytest.mark.parametrize("name", ["paper-n8", "snake-n8", "dual-n8"])
@pytest.mark.parametrize("controller", ["smooth", "previous"])
@pytest.mark.parametrize("t", [5.0, 5.3])  # kappa = 0 (smooth: u = B^-1 A v) and kappa != 0
@pytest.mark.parametrize("n_obs", [0, 1, 3])
def test_kernel_equals_numpy_every_mode(name, controller, t, n_obs, rng):
    b = load_build(name)
    tab = model.mode_table(b, "full")
    w, phi = _poses(b, rng, len(tab))
    wd, wdd = control.paper_trajectory()(t)
    obs = rng.uniform(-1.0, 1.0, (n_obs, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no floating-point warnings from the kernel
        r = control.control_step(b, controller, t, 5.0, w, phi, tab.rows, wd, wdd, obs, margin=True)
    ref = S.control_step_numpy(b, controller, t, 5.0, w, phi, tab.rows, wd, wdd, obs, margin=True)
    ok = ref.s > 1e-3  # u and w_dot are ill-conditioned at singular poses: compare where the tick would use them
    assert ok.sum() > 0.8 * len(tab)
    _close(r.u[ok], ref.u[ok], 1e-9)
    _close(r.w_dot[ok], ref.w_dot[ok], 1e-9)
    _close(r.s, ref.s, 1e-9)
    for f in ("V", "d_min", "margin", "kappa"):
        _close(getattr(r, f), getattr(ref, f), 1e-12)
    assert (r.d_min == np.inf).all() == (n_obs == 0)


def test_kernel_broadcasts_like_numpy(paper, rng):
    """One pose in every mode (w (3,), rows (N, m)), a pose batch in one mode, one pose in one mode,
    and (2, N) leading axes: the values of the numpy path, every output with the full broadcast batch shape
    (numpy leaves the pose-only V and d_min at the pose batch's shape)."""
    tab = model.mode_table(paper, "full")
    w, phi = _poses(paper, rng, 6)
    wd, wdd = control.paper_trajectory()(2.2)
    obs = np.array([[0.3, -0.2]])
    cases = [
        (w[0], phi[0], tab.rows),
        (w, phi, tab.rows[7]),
        (w[0], phi[0], tab.rows[7]),
        (w[:2, None], phi[:2, None], tab.rows[None, :20]),
    ]
    for ww, pp, rr in cases:
        r = control.control_step(paper, "smooth", 2.2, 2.0, ww, pp, rr, wd, wdd, obs, margin=True)
        ref = S.control_step_numpy(paper, "smooth", 2.2, 2.0, ww, pp, rr, wd, wdd, obs, margin=True)
        batch = np.broadcast_shapes(ww.shape[:-1], pp.shape[:-1], rr.shape[:-1])
        for f in FIELDS:
            assert getattr(r, f).shape == batch + getattr(ref, f).shape[len(np.shape(getattr(ref, f))) - (1 if f in ("u", "w_dot") else 0):], f
            _close(getattr(r, f), np.broadcast_to(getattr(ref, f), getattr(r, f).shape), 1e-9)


def test_kernel_flags_and_errors(paper, rng):
    tab = model.mode_table(paper, "reduced")
    w, phi = _poses(paper, rng, 1)
    wd, wdd = control.paper_trajectory()(1.2)
    r = control.control_step(paper, "smooth", 1.2, 1.0, w[0], phi[0], tab.rows[1], wd, wdd, np.zeros((0, 2)), head=False)
    assert r.w_dot is None and r.margin is None
    assert r.V == 0.0 and r.d_min == np.inf and np.all(np.isfinite(r.u))
    with pytest.raises(ValueError, match="unknown controller 'bogus'"):
        control.control_step(paper, "bogus", 1.2, 1.0, w[0], phi[0], tab.rows[1], wd, wdd, np.zeros((0, 2)))


def test_kernel_nan_pose_gives_nan_not_an_exception(paper):
    """A NaN pose (the daemon's guard rejects it first) propagates as NaN; nothing raises or crashes."""
    tab = model.mode_table(paper, "reduced")
    wd, wdd = control.paper_trajectory()(1.2)
    w = np.array([np.nan, 0.0, 0.0])
    with np.errstate(invalid="ignore"):
        r = control.control_step(paper, "smooth", 1.2, 1.0, w, np.zeros(8), tab.rows[0], wd, wdd, np.array([[0.2, 0.1]]), margin=True)
    assert np.isnan(r.u).all() and np.isnan(r.V) and np.isnan(r.d_min)
    assert not (r.margin > 0.0)  # never "stable"


def test_hull_margin_degenerate_supports(paper):
    """One grounded axis (two contacts) spans no polygon: -inf, as model.stability_margin."""
    wd, wdd = control.paper_trajectory()(1.2)
    w, phi = np.array([0.0, 0.0, 0.3]), np.zeros(8)
    one = np.zeros(paper.m, dtype=bool)
    one[[2, paper.n + 2]] = True
    r = control.control_step(paper, "smooth", 1.0, 1.0, w, phi, one, wd, wdd, np.zeros((0, 2)), margin=True)
    ref = model.stability_margin(paper, w, phi, ~one[: paper.n])
    assert r.margin == ref == -np.inf


@pytest.mark.parametrize("distance", ["axis", "body"])
@pytest.mark.parametrize("controller", ["smooth", "previous"])
@pytest.mark.parametrize("n_obs", [1, 3])
def test_kernel_equals_numpy_with_obstacle_radii(controller, n_obs, distance, rng):
    """Obstacles with a radius (d_i to the edge), from the axis points or the links
    (control.obstacle_distance): the kernel and the numpy path agree, and the radius changes V, d_min
    and u (it is not ignored)."""
    b = load_build("paper-n8").with_changes(control={"obstacle_distance": distance})
    tab = model.mode_table(b, "full")
    w, phi = _poses(b, rng, len(tab))
    wd, wdd = control.paper_trajectory()(5.3)
    obs = rng.uniform(-1.0, 1.0, (n_obs, 2))
    radii = rng.uniform(0.01, 0.08, n_obs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = control.control_step(b, controller, 5.3, 5.0, w, phi, tab.rows, wd, wdd, obs, margin=True, radii=radii)
    ref = S.control_step_numpy(b, controller, 5.3, 5.0, w, phi, tab.rows, wd, wdd, obs, margin=True, radii=radii)
    # off singular poses, and off contact (an edge within D_FLOOR: the gradient is ~1/D_FLOOR^2, rounding grows)
    ok = (ref.s > 1e-3) & (ref.d_min > 2e-3)
    assert ok.sum() > 0.5 * len(tab)
    _close(r.u[ok], ref.u[ok], 1e-9)
    _close(r.w_dot[ok], ref.w_dot[ok], 1e-9)
    for f in ("V", "d_min", "margin"):
        _close(getattr(r, f), getattr(ref, f), 1e-12)
    point = control.control_step(b, controller, 5.3, 5.0, w, phi, tab.rows, wd, wdd, obs)
    far = point.d_min > radii.max() + 2e-3
    np.testing.assert_array_less(r.d_min[far], point.d_min[far])
    assert (r.V[far] > point.V[far]).all()
    assert np.abs(r.u - point.u)[ok].max() > 1e-6


def _kernel_obstacle_terms(b, w, phi, obs, body):
    """V, d_min, eta of the compiled kernel's obstacle_terms for one pose."""
    from amrd.control import kernel

    kc, n = kernel.KernelConsts(b), b.n
    zr, zi = np.empty(n + 1), np.empty(n + 1)
    px, py, ax, ay = (np.empty(n) for _ in range(4))
    cx, cy = np.empty(2 * n), np.empty(2 * n)
    kernel.frame(np.asarray(w, dtype=float), np.asarray(phi, dtype=float), kc.prm, kc.ms, zr, zi, px, py, ax, ay, cx, cy)
    eta = np.empty(b.m)
    V, d_min = kernel.obstacle_terms(n, b.m, b.l, np.ascontiguousarray(obs, dtype=float), zr, zi, ax, ay, eta, body)
    return V, d_min, eta


@pytest.mark.parametrize("distance", ["axis", "body"])
@pytest.mark.parametrize("name", ["paper-n8", "dual-n8"])
def test_kernel_obstacle_terms_equal_numpy_both_distances(name, distance, rng):
    """V, d_min and eta of the kernel equal control.cost's for either distance, with and without radii
    (1e-9 relative; off contact, where the D_FLOOR gradient ~1/D_FLOOR^2 amplifies rounding)."""
    b = load_build(name)
    compared = 0
    for _ in range(40):
        w, phi = _poses(b, rng, 1)
        obs = np.c_[rng.uniform(-1.0, 1.0, (3, 2)), rng.uniform(0.0, 0.05, 3)]
        for o in (obs, obs[:, :2]):
            V, d_min, eta = control.obstacle_terms(b, w[0], phi[0], o, distance)
            if d_min < 2e-3:
                continue
            Vk, dk, etak = _kernel_obstacle_terms(b, w[0], phi[0], o, distance == "body")
            _close(Vk, V, 1e-9)
            _close(dk, d_min, 1e-9)
            _close(etak, eta, 1e-9)
            compared += 1
    assert compared > 60


def test_body_eta_equals_finite_differences_clamped_and_interior(rng):
    """eta of the body distance (envelope theorem, docs/design.md §Inputs) against central differences
    of V, numpy and kernel, with the closest point clamped at either end of a link (t* = -1, +1), in its
    middle (t* = 0) and between."""
    from amrd.control.cost import obstacle_distances

    b = load_build("paper-n8")
    seen = set()
    h = 1e-6
    for trial in range(24):
        w, phi = _poses(b, rng, 1)
        w, phi = w[0], phi[0]
        i = trial % b.n
        a = (-1.7, 1.7, 0.0, 0.5)[trial % 4]  # along link i from its axis point, in units of l
        side = rng.choice([-1.0, 1.0]) * rng.uniform(0.04, 0.1)
        th = model.thetas(w, phi)[i]
        p = model.axis_points(b, w, phi)[i]
        o = np.array([p + a * b.l * model.e(th) + side * model.e_perp(th), [0.5, -0.4]])
        d, t = obstacle_distances(b, w, phi, o, "body")
        if d.min() < 5e-3:
            continue  # the pose folds another link onto the obstacle: not the case under test
        t_i = t[0, i]
        seen.add(-1.0 if t_i == -1.0 else 1.0 if t_i == 1.0 else 0.0 if abs(t_i) < 1e-9 else 0.5)
        V, _, eta = control.obstacle_terms(b, w, phi, o, "body")
        etak = _kernel_obstacle_terms(b, w, phi, o, True)[2]
        fd = np.empty(b.n)
        fdk = np.empty(b.n)
        for j in range(b.n):
            dp = np.zeros(b.n)
            dp[j] = h
            fd[j] = (control.cost_V(b, w, phi + dp, o, "body") - control.cost_V(b, w, phi - dp, o, "body")) / (2 * h)
            fdk[j] = (_kernel_obstacle_terms(b, w, phi + dp, o, True)[0] - _kernel_obstacle_terms(b, w, phi - dp, o, True)[0]) / (2 * h)
        scale = np.abs(fd).max()
        assert np.abs(eta[: b.n] - fd).max() <= 1e-5 * scale, (a, t_i)
        assert np.abs(etak[: b.n] - fdk).max() <= 1e-5 * scale, (a, t_i)
        assert np.all(eta[b.n:] == 0)
    assert seen == {-1.0, 1.0, 0.0, 0.5}


@pytest.mark.parametrize("name", ["paper-n8", "dual-n8"])
@pytest.mark.parametrize("controller", ["smooth", "previous"])
@pytest.mark.parametrize("distance", ["axis", "body"])
def test_single_pose_call_equals_the_broadcast(name, controller, distance, rng):
    """The tick's single pose in one mode takes kernel.step_one (one compiled call); the same pose as a batch of
    one takes the gufunc. Same equations: the same outputs to 1e-12, every mode, random poses, obstacles
    with and without radii, margin and w_dot on and off."""
    b = load_build(name).with_changes(control={"obstacle_distance": distance})
    tab = model.mode_table(b, "full")
    wd, wdd = control.paper_trajectory()(5.3)
    checked = 0
    for j in range(len(tab)):
        w, phi = (x[0] for x in _poses(b, rng, 1))
        obs = rng.uniform(-1.0, 1.0, (int(rng.integers(0, 4)), 2))
        radii = rng.uniform(0.0, 0.2, obs.shape[0]) if j % 2 else None
        margin, head = bool(j % 3), bool(j % 4)
        one = control.control_step(b, controller, 5.3, 5.0, w, phi, tab.rows[j], wd, wdd, obs, margin=margin,
                                   head=head, radii=radii)
        batch = control.control_step(b, controller, 5.3, 5.0, w[None], phi[None], tab.rows[j][None], wd[None],
                                     wdd[None], obs[None], margin=margin, head=head, radii=radii)
        for f in ("u", "w_dot", "s", "V", "d_min", "kappa", "margin"):
            a, ref = getattr(one, f), getattr(batch, f)
            if ref is None:
                assert a is None, f
                continue
            assert np.shape(a) == np.shape(ref)[1:], f
            _close(a, np.asarray(ref)[0], 1e-12)
        checked += 1
    assert checked == len(tab)


@pytest.mark.parametrize("name", ["paper-n8", "dual-n8"])
def test_support_margin_equals_the_numpy_hull(name, rng):
    """The lift sequence's early-lift check takes control.step.support_margin (kernel.margin_one, one compiled
    call); model.stability.stability_margin is the numpy definition: equal to 1e-12, -inf where the grounded
    axes span no polygon, on random poses and random lifted sets."""
    b = load_build(name)
    w, phi = _poses(b, rng, 60)
    for j in range(60):
        lifted = rng.random(b.n) < (0.2 if j % 3 else 0.9)
        got = S.support_margin(b, w[j], phi[j], lifted)
        ref = float(model.stability_margin(b, w[j], phi[j], lifted))
        assert isinstance(got, float)
        _close(got, ref, 1e-12)
