"""Paper-style figures (Figs. 7, 8, 10) from a dict of time series — shared by `amrd sim`, `amrctl plot`
and the HIL report. matplotlib is imported lazily, with the Agg backend.

Series keys (T samples): t (T,), w (T,3), w_d (T,3), u (T, n+n_w) = [phi_dot, rho_dot], phi (T,n) optional,
lifted (T,n) bool, mode (T,) int, s, V, d_min (T,), obstacles (T,k,2) optional; mode_labels (list, the
table's labels by index) and state (T,) str (the daemon's state; STOPPED / ESTOP / FAULT periods are
shaded) optional. The build gives the geometry for the motion snapshots and the joint limit.

Conventions: θ is unwrapped (no ±π jumps) and axes never use an offset; per-axis traces take colours
from one sequential colour map with a colour bar naming the axis index; µs is written µs.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from amrd.build.config import Build
from amrd.model.kinematics import axis_points, joint_points
from amrd.extras import require


def _save(plt, fig, path):
    """The figure laid out, written to `path` (120 dpi) and closed; the path."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def pyplot():

    matplotlib = require("matplotlib", "plots", "plotting")

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_SHADE = {"STOPPED": "tab:orange", "ESTOP": "tab:red", "FAULT": "tab:purple"}


def _no_offset(ax) -> None:
    ax.ticklabel_format(axis="y", useOffset=False)


def shade_states(ax, series: dict) -> None:
    """Shade the periods where the daemon was STOPPED / ESTOP / FAULT (series['state'], if given)."""
    st = series.get("state")
    if st is None or not len(st):
        return
    t = np.asarray(series["t"], dtype=float)
    st = np.asarray(st)
    seen = set()
    i = 0
    while i < len(st):
        j = i
        while j + 1 < len(st) and st[j + 1] == st[i]:
            j += 1
        c = _SHADE.get(str(st[i]))
        if c is not None:
            t1 = t[j + 1] if j + 1 < len(t) else t[j]
            ax.axvspan(t[i], t1, color=c, alpha=0.15, lw=0, label=None if st[i] in seen else str(st[i]))
            seen.add(st[i])
        i = j + 1


def _axis_colours(plt, k: int):
    cmap = plt.get_cmap("viridis")
    return [cmap(i / max(1, k - 1)) for i in range(k)]


def _axis_colourbar(plt, fig, ax, k: int, what: str) -> None:
    """A colour bar that names the axis (1-based) of each trace colour."""
    import matplotlib as mpl

    norm = mpl.colors.BoundaryNorm(np.arange(0.5, k + 1.5), plt.get_cmap("viridis", k).N)
    sm = mpl.cm.ScalarMappable(norm=norm, cmap=plt.get_cmap("viridis", k))
    cb = fig.colorbar(sm, ax=ax, ticks=np.arange(1, k + 1), pad=0.01, fraction=0.04)
    cb.set_label(what)


def motion_snapshots(build: Build, series: dict, path: Path, n_snap: int = 6, title: str = "") -> Path:
    """(a) Motions: the body at evenly spaced times, lifted axes in pink, the obstacle and the head path.
    The figure takes the aspect of what it shows (no half-empty figure), the legend outside the axes."""
    plt = pyplot()
    t = series["t"]
    idx = np.linspace(0, len(t) - 1, n_snap).round().astype(int)
    allx, ally = [], []
    for i in idx:
        J = joint_points(build, series["w"][i], series["phi"][i])
        allx += [series["w"][i][0], *J[:, 0]]
        ally += [series["w"][i][1], *J[:, 1]]
    obs_all = series.get("obstacles")
    if obs_all is not None:
        o = np.asarray(obs_all, dtype=float).reshape(-1, 2)
        o = o[np.isfinite(o).all(axis=1)]
        allx += list(o[:, 0])
        ally += list(o[:, 1])
    allx += list(series["w_d"][:, 0])
    ally += list(series["w_d"][:, 1])
    span_x = max(np.ptp(allx), 0.1) * 1.1
    span_y = max(np.ptp(ally), 0.1) * 1.1
    width = 10.0
    height = float(np.clip(width * 0.8 * span_y / span_x + 1.4, 3.0, 9.0))
    fig, ax = plt.subplots(figsize=(width, height))
    cmap = plt.get_cmap("viridis")
    phi = series["phi"]
    for c, i in enumerate(idx):
        col = cmap(c / max(1, n_snap - 1))
        w = series["w"][i]
        J = joint_points(build, w, phi[i])
        pts = np.vstack((w[None, :2], J))
        ax.plot(pts[:, 0], pts[:, 1], "-", color=col, lw=2, alpha=0.9, label=f"t = {t[i]:.1f} s")
        P = axis_points(build, w, phi[i])
        lifted = series["lifted"][i].astype(bool)
        ax.plot(P[~lifted, 0], P[~lifted, 1], "o", color=col, ms=5)
        ax.plot(P[lifted, 0], P[lifted, 1], "o", color="hotpink", ms=8, mec="k", mew=0.5)
        ax.plot(*w[:2], ">", color=col, ms=7)
        obs = series.get("obstacles")
        if obs is not None and len(obs[i]):
            for o in np.atleast_2d(obs[i]):
                ax.add_patch(plt.Circle(o, 0.02, color=col, alpha=0.6))
    ax.plot(series["w_d"][:, 0], series["w_d"][:, 1], "k--", lw=0.8, label="head desired")
    ax.plot([], [], "o", color="hotpink", mec="k", label="lifted axis")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.set_title(title or "Motion (lifted axes in pink, obstacle as disc)")
    return _save(plt, fig, path)


def unwrapped(w, w_d):
    """Copies of w, w_d (T, 3) with θ unwrapped (no ±π jumps) and w_d's θ on the same turn as w's."""
    w, w_d = np.array(w, dtype=float), np.array(w_d, dtype=float)
    w[:, 2] = np.unwrap(w[:, 2])
    w_d[:, 2] = np.unwrap(w_d[:, 2])
    w_d[:, 2] += 2 * np.pi * np.round((w[:, 2] - w_d[:, 2]) / (2 * np.pi))
    return w, w_d


def head_tracking(series: dict, path: Path, title: str = "") -> Path:
    """(b) w against w_d."""
    plt = pyplot()
    t = series["t"]
    w, w_d = unwrapped(series["w"], series["w_d"])
    fig, axs = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for k, (name, unit) in enumerate((("x_h", "m"), ("y_h", "m"), ("θ_h (unwrapped)", "rad"))):
        axs[k].plot(t, w[:, k], label=name)
        axs[k].plot(t, w_d[:, k], "--", label=name + " desired")
        axs[k].set_ylabel(f"{name} [{unit}]")
        axs[k].grid(alpha=0.3)
        _no_offset(axs[k])
        shade_states(axs[k], series)
        axs[k].legend(fontsize=7)
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(title or "Head pose w and desired w_d")
    return _save(plt, fig, path)


def indicators(series: dict, path: Path, title: str = "") -> Path:
    """(c) s, d_min (the controller's cost distance) with the footprint clearance beside it when the series
    has it (amrd.sim.metrics.clearance, < 0 a collision), V and the mode sigma over time."""
    plt = pyplot()
    t = series["t"]
    fig, axs = plt.subplots(4, 1, figsize=(8, 7), sharex=True)
    axs[0].plot(t, series["s"])
    axs[0].set_ylabel("s")
    axs[1].plot(t, series["d_min"], label="d_min (cost)")
    if "clearance" in series:
        c = np.asarray(series["clearance"], dtype=float)
        axs[1].plot(t, np.where(np.isfinite(c), c, np.nan), ls="--", label="footprint clearance")
        axs[1].axhline(0.0, color="k", lw=0.6)
        axs[1].legend(fontsize=7)
    axs[1].set_ylabel("d_min [m]")
    axs[2].plot(t, series["V"])
    axs[2].set_ylabel("V [1/m]")
    mode = np.asarray(series["mode"], dtype=int)
    labels = series.get("mode_labels")
    used = np.unique(mode)
    if labels is not None and len(used) <= 12:
        # sigma by its label: the used modes as evenly spaced levels named by their lifted sets
        level = np.searchsorted(used, mode)
        axs[3].step(t, level, where="post")
        axs[3].set_yticks(np.arange(len(used)))
        axs[3].set_yticklabels([labels[i] for i in used], fontsize=6)
        axs[3].set_ylabel("σ (lifted axes)")
    else:
        axs[3].step(t, mode, where="post")
        axs[3].set_ylabel("σ (table index)")
    for a in axs:
        a.grid(alpha=0.3)
        shade_states(a, series)
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(title or "Singularity s, d_min, V and mode σ")
    return _save(plt, fig, path)


def rates(series: dict, n: int, path: Path, which: str = "phi", title: str = "") -> Path:
    """(d) phi_dot or (e) rho_dot over time, one line per joint / wheel."""
    plt = pyplot()
    t = series["t"]
    u = series["u"]
    cols = u[:, :n] if which == "phi" else u[:, n:]
    fig, ax = plt.subplots(figsize=(8.6, 3.6))
    colours = _axis_colours(plt, cols.shape[1])
    for k in range(cols.shape[1]):
        ax.plot(t, cols[:, k], lw=1, color=colours[k])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("φ̇ [rad/s]" if which == "phi" else "ρ̇ [rad/s]")
    ax.grid(alpha=0.3)
    shade_states(ax, series)
    _axis_colourbar(plt, fig, ax, cols.shape[1], "joint" if which == "phi" else "wheel")
    ax.set_title(title or ("Joint rates φ̇" if which == "phi" else "Wheel rates ρ̇"))
    return _save(plt, fig, path)


def overlay_phi_dot(runs: dict[str, dict], n: int, path: Path, joint: int | None = None) -> Path:
    """φ̇ of several controllers on one figure (one panel per controller, shared axes)."""
    plt = pyplot()
    fig, axs = plt.subplots(len(runs), 1, figsize=(8, 2.6 * len(runs)), sharex=True, sharey=True, squeeze=False)
    for a, (name, s) in zip(axs[:, 0], runs.items()):
        cols = s["u"][:, :n] if joint is None else s["u"][:, joint : joint + 1]
        colours = _axis_colours(plt, cols.shape[1])
        for k in range(cols.shape[1]):
            a.plot(s["t"], cols[:, k], lw=1, color=colours[k], label=f"φ̇{(joint or 0) + k + 1}")
        a.set_ylabel(f"{name}\nφ̇ [rad/s]")
        a.grid(alpha=0.3)
        shade_states(a, s)
        a.legend(fontsize=6, ncol=min(8, cols.shape[1]), loc="upper right")
    axs[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Joint rates φ̇: controllers compared")
    return _save(plt, fig, path)


def joint_angles(build: Build, series: dict, path: Path, title: str = "") -> Path:
    """φ per joint against the limit ±limits.joint_angle."""
    plt = pyplot()
    t = series["t"]
    phi = np.asarray(series["phi"], dtype=float)
    lim = build.joint_angle_max
    fig, ax = plt.subplots(figsize=(8.6, 3.6))
    colours = _axis_colours(plt, phi.shape[1])
    for k in range(phi.shape[1]):
        ax.plot(t, phi[:, k], lw=1, color=colours[k])
    for sgn in (1, -1):
        ax.axhline(sgn * lim, color="tab:red", ls="--", lw=1, label="limits.joint_angle" if sgn > 0 else None)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("φ [rad]")
    ax.grid(alpha=0.3)
    shade_states(ax, series)
    ax.legend(fontsize=7, loc="upper right")
    _axis_colourbar(plt, fig, ax, phi.shape[1], "joint")
    ax.set_title(title or f"Joint angles φ (limit ±{lim:g} rad)")
    return _save(plt, fig, path)


def paper_figures(build: Build, series: dict, outdir: str | Path, prefix: str = "", title: str = "") -> list[Path]:
    """All of (a)-(e) into outdir; returns the paths written."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    p = prefix + ("_" if prefix and not prefix.endswith("_") else "")
    paths = [
        motion_snapshots(build, series, out / f"{p}motion.png", title=title),
        head_tracking(series, out / f"{p}w.png", title=title),
        indicators(series, out / f"{p}indicators.png", title=title),
        rates(series, build.n, out / f"{p}phi_dot.png", "phi", title=title),
        joint_angles(build, series, out / f"{p}phi.png", title=title),
    ]
    if build.n_w:
        paths.append(rates(series, build.n, out / f"{p}rho_dot.png", "rho", title=title))
    return paths
