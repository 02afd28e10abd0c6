"""Paper-style figures (Figs. 7, 8, 10) from a dict of time series — shared by `amrd sim`, `amrctl plot`
and the HIL report. matplotlib is imported lazily, with the Agg backend.

Series keys (T samples): t (T,), w (T,3), w_d (T,3), u (T, n+n_w) = [phi_dot, rho_dot], phi (T,n) optional,
lifted (T,n) bool, mode (T,) int, s, V, d_min (T,), obstacles (T,k,2) optional.
The build gives the geometry for the motion snapshots.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import Build
from .model.kinematics import axis_points, joint_points


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def motion_snapshots(build: Build, series: dict, path: Path, n_snap: int = 6, title: str = "") -> Path:
    """(a) Motions: the body at evenly spaced times, lifted axes in pink, the obstacle and the head path."""
    plt = _plt()
    t = series["t"]
    idx = np.linspace(0, len(t) - 1, n_snap).round().astype(int)
    fig, ax = plt.subplots(figsize=(9, 4.8))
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
    ax.legend(fontsize=7, loc="best", ncol=2)
    ax.set_title(title or "Motion (lifted axes in pink, obstacle as disc)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def head_tracking(series: dict, path: Path, title: str = "") -> Path:
    """(b) w against w_d."""
    plt = _plt()
    t = series["t"]
    fig, axs = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for k, (name, unit) in enumerate((("x_h", "m"), ("y_h", "m"), ("θ_h", "rad"))):
        axs[k].plot(t, series["w"][:, k], label=name)
        axs[k].plot(t, series["w_d"][:, k], "--", label=name + " desired")
        axs[k].set_ylabel(f"{name} [{unit}]")
        axs[k].grid(alpha=0.3)
        axs[k].legend(fontsize=7)
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(title or "Head pose w and desired w_d")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def indicators(series: dict, path: Path, title: str = "") -> Path:
    """(c) s, d_min, V and the mode sigma over time."""
    plt = _plt()
    t = series["t"]
    fig, axs = plt.subplots(4, 1, figsize=(8, 7), sharex=True)
    axs[0].plot(t, series["s"])
    axs[0].set_ylabel("s")
    axs[1].plot(t, series["d_min"])
    axs[1].set_ylabel("d_min [m]")
    axs[2].plot(t, series["V"])
    axs[2].set_ylabel("V [1/m]")
    axs[3].step(t, series["mode"], where="post")
    axs[3].set_ylabel("σ")
    for a in axs:
        a.grid(alpha=0.3)
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(title or "Singularity s, d_min, V and mode σ")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def rates(series: dict, n: int, path: Path, which: str = "phi", title: str = "") -> Path:
    """(d) phi_dot or (e) rho_dot over time, one line per joint / wheel."""
    plt = _plt()
    t = series["t"]
    u = series["u"]
    cols = u[:, :n] if which == "phi" else u[:, n:]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for k in range(cols.shape[1]):
        ax.plot(t, cols[:, k], lw=1, label=f"{'φ̇' if which == 'phi' else 'ρ̇'}{k + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("φ̇ [rad/s]" if which == "phi" else "ρ̇ [rad/s]")
    ax.grid(alpha=0.3)
    if cols.shape[1] <= 16:
        ax.legend(fontsize=6, ncol=8, loc="upper right")
    ax.set_title(title or ("Joint rates φ̇" if which == "phi" else "Wheel rates ρ̇"))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def overlay_phi_dot(runs: dict[str, dict], n: int, path: Path, joint: int | None = None) -> Path:
    """φ̇ of several controllers on one figure (one panel per controller, shared axes)."""
    plt = _plt()
    fig, axs = plt.subplots(len(runs), 1, figsize=(8, 2.6 * len(runs)), sharex=True, sharey=True, squeeze=False)
    for a, (name, s) in zip(axs[:, 0], runs.items()):
        cols = s["u"][:, :n] if joint is None else s["u"][:, joint : joint + 1]
        for k in range(cols.shape[1]):
            a.plot(s["t"], cols[:, k], lw=1)
        a.set_ylabel(f"{name}\nφ̇ [rad/s]")
        a.grid(alpha=0.3)
    axs[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Joint rates φ̇: controllers compared")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
    ]
    if build.n_w:
        paths.append(rates(series, build.n, out / f"{p}rho_dot.png", "rho", title=title))
    return paths
