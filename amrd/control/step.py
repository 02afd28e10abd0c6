"""One control update (the tick) and its closed-loop derivative, shared by the daemon, the simulator
and the mode selector's prediction — one batched implementation (docs/design.md §Architecture).

`control_step` runs the compiled kernel (control.kernel, numba) by default; AMRD_KERNEL=numpy selects
the same equations written with numpy (`control_step_numpy`, the reference of tests/unit/amrd/test_kernel.py),
which is also the path when numba cannot be imported (a warning says so). AMRD_KERNEL=numba makes a
missing numba an error. `KERNEL` names the path in use.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from amrd.build.config import Build
from amrd.model.kinematics import constraint_matrices_f, frame
from amrd.model.modes import gram, singularity_from_gram
from amrd.model.stability import stability_margin, stability_margin_f
from amrd.control.cost import obstacle_terms_f
from amrd.control.kernel_choice import load_kernels
from amrd.control.inputs import control_law_w, kappa, main_task_v


@dataclass
class StepResult:
    """Output of `control_step`, shapes with the leading batch '...'.

    u (..., m) = [phi_dot, rho_dot]; w_dot (..., 3) that the grounded constraints give for u;
    s, V, d_min, kappa (...,); margin (...,) the static-stability margin of the input pose in the
    mode (only with `control_step(..., margin=True)`, else None).
    """

    u: np.ndarray
    w_dot: np.ndarray | None
    s: np.ndarray
    V: np.ndarray
    d_min: np.ndarray
    kappa: np.ndarray
    margin: np.ndarray | None = None
    margin_lifted: float | None = None  # `control_step(..., margin_lifted=...)`: that support's margin [m]


_CTRL = {"smooth": 0, "previous": 1}


def _load_kernel():
    loaded = load_kernels(("amrd.control.kernel",), "control_step", "slower tick")
    return None if loaded is None else loaded[0]


_kernel = _load_kernel()
KERNEL = "numpy" if _kernel is None else "numba"
_KC: "weakref.WeakKeyDictionary[Build, object]" = weakref.WeakKeyDictionary()


_last = [None, None]  # (build, KernelConsts) of the last call: the tick's build, without a weak-key lookup


def _consts(build: Build):
    """The kernel's constants of `build` (kernel.KernelConsts), made once per Build."""
    if _last[0] is build:
        return _last[1]
    kc = _KC.get(build)
    if kc is None:
        kc = _KC[build] = _kernel.KernelConsts(build)
    _last[0], _last[1] = build, kc
    return kc


def with_radii(obstacles, radii) -> np.ndarray:
    """Obstacle centres (..., k, 2) with their radii (k,) as a third column (..., k, 3), the form the cost
    takes (control.cost: d = centre distance - radius); the centres alone when radii is None or all 0."""
    obstacles = np.asarray(obstacles, dtype=float)
    if radii is None:
        return obstacles
    r = np.asarray(radii, dtype=float).reshape(-1)
    if r.shape[0] != obstacles.shape[-2] or not any(r.tolist()):  # (a Python any of k floats: ~10x np.any's cost less)
        return obstacles
    out = np.empty(obstacles.shape[:-1] + (3,))  # (a concatenate of a broadcast costs ~10 us at k = 2)
    out[..., :2] = obstacles
    out[..., 2] = r
    return out


def control_step(build: Build, controller: str, t, t_k, w, phi, rows, w_d, wd_dot, obstacles, *,
                 margin: bool = False, head: bool = True, radii=None, margin_lifted=None) -> StepResult:
    """Eq (21) (smooth) or (17) (previous) at time t in the mode whose row mask is `rows`.

    w (...,3), phi (...,n), rows (...,m) bool, w_d / wd_dot (...,3), obstacles (...,k,2); radii (k,) the
    obstacles' radii [m] (None: points), d_i measured to their edge.
    One pose batch may be evaluated in several modes by broadcasting (w (3,), rows (N, m)).
    margin=True also returns the stability margin (model.stability_margin) of the pose with the
    mode's grounded axes (the guard of the tick and of the prediction), from the same kinematics.
    head=False skips w_dot (None): the prediction knows w in closed form (selection.predict_costs).
    The tick's case, one pose in one mode (every argument 1-D, obstacles (k, 2)), is one call of the
    compiled step (kernel.step_one), s, V, d_min, kappa and margin as numpy float64 scalars (the broadcast
    of one pose gives the same); any other shape goes through the gufunc (kernel.step). Same equations,
    same results (tests/unit/amrd/test_kernel.py).
    margin_lifted (n,) bool, one pose only: also `support_margin(build, w, phi, margin_lifted)` (float, in
    `margin_lifted` of the result), in the same compiled call (kernel.step_one_early) when the tick's case
    takes the kernel: the lift sequence's early-lift check without a second call.
    """
    obstacles = with_radii(obstacles, radii)
    if _kernel is None:
        r = control_step_numpy(build, controller, t, t_k, w, phi, rows, w_d, wd_dot, obstacles, margin=margin, head=head)
        if margin_lifted is not None:
            r.margin_lifted = support_margin(build, w, phi, margin_lifted)
        return r
    c = _CTRL.get(controller)
    if c is None:
        raise ValueError(f"unknown controller {controller!r}, expected 'smooth' or 'previous'")
    kc = _consts(build)
    k = kappa(build, t, t_k, controller)
    flags = (2 if head else 0) | (1 if margin else 0) | kc.dist_flag
    if _single(w, phi, rows, w_d, wd_dot, obstacles):
        ml = None
        if margin_lifted is None:
            u, w_dot, out = _kernel.step_one(w, phi, rows, w_d, wd_dot, obstacles, float(k), c, flags, kc.prm, kc.wax,
                                             kc.lw, kc.ms)
            s, V, d_min, mg = out  # numpy float64 scalars, as the gufunc's 0-d outputs read
        else:
            u, w_dot, out = _kernel.step_one_early(w, phi, rows, w_d, wd_dot, obstacles, float(k), c, flags, kc.prm,
                                                   kc.wax, kc.lw, kc.ms, ~np.asarray(margin_lifted, dtype=bool))
            s, V, d_min, mg, ml = out
            ml = float(ml)
        r = _NEW(StepResult)  # StepResult(...) without the dataclass __init__'s call (the tick's case)
        r.__dict__.update(u=u, w_dot=w_dot if head else None, s=s, V=V, d_min=d_min, kappa=np.float64(k),
                          margin=mg if margin else None, margin_lifted=ml)
        return r
    if margin_lifted is not None:
        raise ValueError("control_step: margin_lifted is for one pose in one mode (1-D arguments)")
    u, w_dot, s, V, d_min, mg = _kernel.step(w, phi, rows, w_d, wd_dot, obstacles, k, c, flags,
                                             kc.prm, kc.wax, kc.lw, kc.ms)
    return StepResult(u=u, w_dot=w_dot if head else None, s=s, V=V, d_min=d_min, kappa=np.full(V.shape, k),
                      margin=mg if margin else None)


_F64 = np.dtype(float)
_NEW = object.__new__


def support_margin(build: Build, w, phi, lifted) -> float:
    """The static stability margin [m] of one pose w (3,), phi (n,) with the axes `lifted` (n,) bool up:
    model.stability.stability_margin, through the compiled kernel (one call, ~100x cheaper than the numpy
    hull at batch size 1) when it is loaded."""
    grounded = ~np.asarray(lifted, dtype=bool)
    w, phi = np.asarray(w, dtype=float), np.asarray(phi, dtype=float)
    if _kernel is None or w.ndim != 1 or phi.ndim != 1:
        return float(stability_margin(build, w, phi, ~grounded))
    kc = _consts(build)
    return float(_kernel.margin_one(w, phi, grounded, kc.prm, kc.ms))


def _single(w, phi, rows, w_d, wd_dot, obstacles) -> bool:
    """One pose in one mode, in the dtypes the compiled step takes as they are (no conversion)."""
    nd = np.ndarray
    return (type(w) is nd and type(phi) is nd and type(w_d) is nd and type(wd_dot) is nd and type(rows) is nd
            and type(obstacles) is nd and w.ndim == 1 and phi.ndim == 1 and w_d.ndim == 1 and wd_dot.ndim == 1
            and rows.ndim == 1 and obstacles.ndim == 2 and w.dtype == _F64 and phi.dtype == _F64
            and w_d.dtype == _F64 and wd_dot.dtype == _F64 and obstacles.dtype == _F64 and rows.dtype == np.bool_)


def control_step_numpy(build: Build, controller: str, t, t_k, w, phi, rows, w_d, wd_dot, obstacles, *,
                       margin: bool = False, head: bool = True, radii=None) -> StepResult:
    """`control_step` written with numpy (amrd.model, control.inputs, control.cost): the reference of the
    compiled kernel and the path without numba. Same arguments and results (u and w_dot to ~1e-9 relative
    off singular poses, the rest to ~1e-12: tests/unit/amrd/test_kernel.py)."""
    w = np.asarray(w, dtype=float)
    rows = np.asarray(rows, dtype=bool)
    obstacles = with_radii(obstacles, radii)
    f = frame(build, w, phi)
    A, B = constraint_matrices_f(build, f)
    v = main_task_v(build.K, w, w_d, wd_dot)
    V, d_min, eta = obstacle_terms_f(build, f, obstacles)
    k = kappa(build, t, t_k, controller)
    G = gram(A, rows)[1]
    u, w_dot = control_law_w(build, A, B, rows, v, eta, k, controller, G if head else None)
    return StepResult(
        u=u,
        w_dot=w_dot,
        s=singularity_from_gram(G),
        V=V,
        d_min=d_min,
        kappa=np.full(V.shape, k),
        margin=stability_margin_f(build, w, f, rows[..., : build.n]) if margin else None,
    )
