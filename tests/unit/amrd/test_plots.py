"""The figures people read: θ unwrapped, STOPPED/ESTOP/FAULT shaded, σ by its label, joint angles against
the limit, one figure per kind written for sim series with and without the optional keys."""
import numpy as np

from amrd.sim import plots
from amrd.build.config import load_build


def _series(T=200, n=8, n_w=8):
    t = np.linspace(0, 2, T)
    th = np.pi + 0.3 * np.sin(3 * t)  # crosses +pi -> wraps to -pi in a mocap stream
    w = np.stack([0.01 * t, 0 * t, np.angle(np.exp(1j * th))], axis=1)
    w_d = np.stack([0.01 * t, 0 * t, np.full(T, np.pi)], axis=1)
    phi = 0.2 * np.sin(t[:, None] + np.arange(n))
    mode = (t > 1).astype(int) * 3
    state = np.array(["RUNNING"] * (T // 2) + ["STOPPED"] * (T // 4) + ["ESTOP"] * (T - T // 2 - T // 4))
    return {"t": t, "w": w, "w_d": w_d, "phi": phi, "u": np.zeros((T, n + n_w)), "lifted": np.zeros((T, n), bool),
            "mode": mode, "s": np.ones(T), "V": np.ones(T), "d_min": np.ones(T), "state": state,
            "mode_labels": [f"m{i}" for i in range(8)]}


def test_theta_unwrapped_without_jumps_and_on_the_desired_turn():
    s = _series()
    assert np.abs(np.diff(s["w"][:, 2])).max() > 6.0  # the raw series jumps by ~2 pi
    w, w_d = plots.unwrapped(s["w"], s["w_d"])
    assert np.abs(np.diff(w[:, 2])).max() < 0.1
    assert np.abs(w[:, 2] - w_d[:, 2]).max() < 0.31


def test_states_shaded_once_per_period():
    plt = plots.pyplot()
    fig, ax = plt.subplots()
    plots.shade_states(ax, _series())
    labels = [p.get_label() for p in ax.patches]
    plt.close(fig)
    assert labels == ["STOPPED", "ESTOP"]
    fig, ax = plt.subplots()
    plots.shade_states(ax, {k: v for k, v in _series().items() if k != "state"})
    assert len(ax.patches) == 0
    plt.close(fig)


def test_paper_figures_written_with_joint_angles(tmp_path):
    b = load_build("paper-n8")
    paths = plots.paper_figures(b, _series(), tmp_path, prefix="x")
    names = sorted(p.name for p in paths)
    assert names == ["x_indicators.png", "x_motion.png", "x_phi.png", "x_phi_dot.png", "x_rho_dot.png", "x_w.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
    # without the optional keys as well
    s = {k: v for k, v in _series().items() if k not in ("state", "mode_labels")}
    assert len(plots.paper_figures(b, s, tmp_path / "plain")) == 6
