"""The supervisor (amrd.control.supervisor): every guard and event of `supervise` on its own, its purity, and
the lock-step identity of the simulator path and the daemon path (same inputs -> the same commands)."""
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from amrd.build.config import load_build
from amrd.control import supervisor as sv
from amrd.control.obstacles import VelocityEstimator
from amrd.control.selection import Prediction, predict_costs, select_mode
from amrd.control.step import StepResult, control_step
from amrd.control.trajectory import Arc, paper_trajectory
from amrd.model.kinematics import constraint_matrices
from amrd.runtime.ports import BusReading, NullNet
from amrd.sim.simulate import paper_obstacle, simulate

W0 = np.array([0.0, 0.0, np.pi])


def paper(**sections):
    b = load_build("paper-n8")
    return b.with_changes(**sections) if sections else b


def inputs(ctx, t, w=W0, phi=None, sel=None, traj=None, obstacles=None):
    obs, vel = paper_obstacle(t) if obstacles is None else (obstacles, np.zeros_like(obstacles))
    return sv.TickInputs(t=t, w=w, phi=np.zeros(ctx.build.n) if phi is None else phi, obstacles=obs,
                         obstacle_vel=vel, trajectory=traj or paper_trajectory(), selection=sel)


def result(index, fallback=False, reason="ok"):
    return SimpleNamespace(index=index, fallback=fallback, reason=reason, elapsed_ms=1.5)


def kinds(events):
    return [e.kind for e in events]


# ------------------------------------------------------------------ switching and the selection request

def test_first_interval_grounded_one_request_at_t1_minus_lead():
    ctx = sv.Context.from_build(paper())
    st = sv.initial_state(ctx)
    requests = []
    for i in range(100):  # [t_0, t_1) at 100 Hz, the measured state held
        t = i * 0.01
        cmd, st, ev = sv.supervise(ctx, st, inputs(ctx, t))
        assert not cmd.lifted.any() and not cmd.switched and "mode_switch" not in kinds(ev)
        if cmd.request is not None:
            requests.append((t, cmd))
    assert len(requests) == 1
    t, cmd = requests[0]
    assert t == pytest.approx(1.0 - ctx.lead) and cmd.request.k == 1
    p = cmd.request.prediction
    h = 1.0 - t
    assert p.t_k == 1.0
    np.testing.assert_allclose(p.w, W0 + h * cmd.w_dot, atol=1e-15)
    np.testing.assert_allclose(p.phi, h * cmd.u[: ctx.build.n], atol=1e-15)
    np.testing.assert_allclose(p.obstacles, paper_obstacle(t)[0] + paper_obstacle(t)[1] * h, atol=1e-15)
    assert st.submitted == 1 and st.k == 0


def test_switch_applies_the_selection_for_t_k():
    ctx = sv.Context.from_build(paper())
    st = replace(sv.initial_state(ctx), submitted=1)
    assert sv.switch_due(ctx, st, 0.99) is None and sv.switch_due(ctx, st, 1.0) == 1
    cmd, nst, ev = sv.supervise(ctx, st, inputs(ctx, 1.0, sel=result(3)))
    assert kinds(ev) == ["mode_switch"]
    d = ev[0].detail
    assert (d["k"], d["from"], d["to"]) == (1, 0, 3) and d["lifted"] == ctx.table.lifted[3].tolist()
    assert nst.mode == 3 and nst.k == 1 and cmd.switched and cmd.t_k == 1.0
    np.testing.assert_array_equal(cmd.lifted, ctx.table.lifted[3])
    # the next tick of the same interval: no switch, the mode stays
    cmd2, nst2, ev2 = sv.supervise(ctx, nst, inputs(ctx, 1.01, sel=result(0)))
    assert not cmd2.switched and nst2.mode == 3 and ev2 == ()


def test_late_selection_keeps_the_mode_one_more_period():
    ctx = sv.Context.from_build(paper())
    st = replace(sv.initial_state(ctx), mode=2, lifted=ctx.table.lifted[2], submitted=1)
    cmd, nst, ev = sv.supervise(ctx, st, inputs(ctx, 1.0, sel=None))
    assert kinds(ev) == ["selection_late"] and ev[0].detail == {"k": 1}
    assert nst.mode == 2 and nst.k == 1 and cmd.switched
    np.testing.assert_array_equal(cmd.lifted, ctx.table.lifted[2])


def test_fallback_selection_reported_and_applied():
    ctx = sv.Context.from_build(paper())
    st = replace(sv.initial_state(ctx), mode=2, lifted=ctx.table.lifted[2], submitted=1)
    cmd, nst, ev = sv.supervise(ctx, st, inputs(ctx, 1.0, sel=result(0, True, "no admissible candidate")))
    assert kinds(ev) == ["selection_fallback", "mode_switch"]
    assert ev[0].msg == "no admissible candidate"
    assert nst.mode == 0 and not cmd.lifted.any()


# ------------------------------------------------------------------ the guards

def test_stability_guard_grounds_every_axis_and_recomputes_the_law():
    # lifting axes 1..6 leaves the CoG outside the support of axes 7, 8
    b = paper(modes={"table": "reduced", "reduced": [[], [1, 2, 3, 4, 5, 6]]})
    ctx = sv.Context.from_build(b)
    st = replace(sv.initial_state(ctx), mode=1, lifted=ctx.table.lifted[1])
    cmd, nst, ev = sv.supervise(ctx, st, inputs(ctx, 0.3))
    assert kinds(ev) == ["guard"] and ev[0].detail["guard"] == "stability"
    assert ev[0].detail["margin"] <= b.stability.margin_m
    assert cmd.margin == ev[0].detail["margin"] and not cmd.stopped
    assert nst.mode == 0 and not nst.lifted.any() and not cmd.lifted.any()
    ref, _, _ = sv.supervise(ctx, sv.grounded(ctx, st), inputs(ctx, 0.3))
    np.testing.assert_array_equal(cmd.u, ref.u)  # the all-grounded law, not the lifted one
    # with the guard off the lifted mode is kept
    ctx_off = replace(ctx, stability_on=False)
    cmd, nst, ev = sv.supervise(ctx_off, st, inputs(ctx_off, 0.3))
    assert "guard" not in kinds(ev) and nst.mode == 1 and math.isinf(cmd.margin)


def test_singularity_guard_grounds_then_stops():
    # s(grounded) = 0.24, s(lift{1,2}) = 0.15 for the straight paper robot
    ctx = sv.Context.from_build(paper(safety={"singularity_min": 0.2}))
    st = replace(sv.initial_state(ctx), mode=1, lifted=ctx.table.lifted[1])
    cmd, nst, ev = sv.supervise(ctx, st, inputs(ctx, 0.3))
    assert kinds(ev) == ["guard"] and ev[0].detail["guard"] == "singularity"
    assert not cmd.stopped and nst.mode == 0 and cmd.s >= 0.2
    ctx = sv.Context.from_build(paper(safety={"singularity_min": 0.5}))
    cmd, nst, ev = sv.supervise(ctx, st, inputs(ctx, 0.3))
    assert kinds(ev) == ["guard", "stop"] and ev[1].detail["guard"] == "singularity"
    assert cmd.stopped and cmd.guard == "singularity" and "singular" in cmd.stop
    assert not cmd.u.any() and not cmd.lifted.any() and cmd.enable
    assert nst.mode == 0 and not nst.u.any()


def test_joint_limit_stop_before_any_switch():
    ctx = sv.Context.from_build(paper())
    st = replace(sv.initial_state(ctx), submitted=1)
    phi = np.zeros(ctx.build.n)
    phi[2] = 1.6  # beyond limits.joint_angle = 1.57
    cmd, nst, ev = sv.supervise(ctx, st, inputs(ctx, 1.0, phi=phi, sel=result(3)))
    assert kinds(ev) == ["stop"] and ev[0].detail["guard"] == "joint_limit"
    assert {k: ev[0].detail[k] for k in ("joint", "node", "value_rad", "limit_rad")} == {
        "joint": 3, "node": 3, "value_rad": 1.6, "limit_rad": 1.57}  # phi_3 (1-based), driven by node 3
    assert "joint 3 (node 3) at +1.600 rad" in cmd.stop and not cmd.u.any() and not cmd.lifted.any()
    assert nst.mode == 0 and nst.k == 0  # the switch is not applied on a stop


@pytest.mark.parametrize("phi", [np.array([0.0, np.nan, 0, 0, 0, 0, 0, 0]), np.zeros(7)])
def test_missing_feedback_stop(phi):
    ctx = sv.Context.from_build(paper())
    cmd, nst, ev = sv.supervise(ctx, sv.initial_state(ctx), inputs(ctx, 0.5, phi=phi))
    assert cmd.stopped and cmd.guard == "feedback" and kinds(ev) == ["stop"]
    assert not cmd.u.any()


def test_nonfinite_pose_stop():
    ctx = sv.Context.from_build(paper())
    cmd, _, ev = sv.supervise(ctx, sv.initial_state(ctx), inputs(ctx, 0.5, w=np.array([0.0, np.inf, np.pi])))
    assert cmd.stopped and cmd.guard == "nonfinite" and ev[0].detail["reason"] == cmd.stop


def test_nonfinite_control_input_stop(monkeypatch):
    ctx = sv.Context.from_build(paper())

    def nan_law(*a, **k):
        r = control_step(*a, **k)
        return StepResult(u=np.full_like(r.u, np.nan), w_dot=r.w_dot, s=r.s, V=r.V, d_min=r.d_min, kappa=r.kappa,
                          margin=r.margin)

    monkeypatch.setattr(sv, "control_step", nan_law)
    cmd, nst, ev = sv.supervise(ctx, sv.initial_state(ctx), inputs(ctx, 0.5))
    assert cmd.stopped and cmd.guard == "nonfinite" and "non-finite control input" in cmd.stop
    assert not cmd.u.any() and np.isfinite(nst.u).all()


def test_rate_limit_scales_the_whole_input_and_keeps_the_constraints():
    b = paper(limits={"joint_rate": 0.05})
    ctx = sv.Context.from_build(b)
    free = replace(ctx, joint_rate_max=math.inf, wheel_rate_max=math.inf)
    traj = Arc(tuple(W0), 0.0, 0.05, 0.2)
    st = sv.initial_state(ctx)
    ref, _, ev_free = sv.supervise(free, st, inputs(free, 0.3, traj=traj))
    cmd, nst, ev = sv.supervise(ctx, st, inputs(ctx, 0.3, traj=traj))
    peak = np.abs(ref.u[: b.n]).max()
    assert peak > 0.05 and ev_free == ()
    assert cmd.u_scale == pytest.approx(0.05 / peak, rel=1e-12) and nst.u_scale == cmd.u_scale
    assert np.abs(cmd.u[: b.n]).max() <= 0.05
    np.testing.assert_allclose(cmd.u, ref.u * cmd.u_scale, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(cmd.w_dot, ref.w_dot * cmd.u_scale, rtol=1e-14, atol=1e-16)
    A, B = constraint_matrices(b, W0, np.zeros(b.n))
    rows = ctx.table.rows[0]
    assert np.abs((A @ cmd.w_dot - B @ cmd.u)[rows]).max() < 1e-12  # eq (16) still holds
    assert kinds(ev) == ["rate_limit"] and ev[0].detail["u_scale"] == cmd.u_scale
    # the event marks the start of a limited stretch only
    _, nst2, ev2 = sv.supervise(ctx, nst, inputs(ctx, 0.31, traj=traj))
    assert ev2 == () and nst2.u_scale < 1.0
    _, nst3, _ = sv.supervise(ctx, nst2, inputs(ctx, 0.32))  # a hold: no limiting
    assert nst3.u_scale == 1.0
    assert kinds(sv.supervise(ctx, nst3, inputs(ctx, 0.33, traj=traj))[2]) == ["rate_limit"]


def test_rate_limit_scale_is_a_hard_bound(rng):
    for _ in range(2000):
        u = rng.normal(size=16) * rng.uniform(0.1, 50.0)
        jr, wr = rng.uniform(0.1, 3.0), rng.uniform(1.0, 30.0)
        s = sv.rate_limit_scale(u, 8, jr, wr)
        assert 0.0 < s <= 1.0
        assert np.abs(u[:8] * s).max() <= jr and np.abs(u[8:] * s).max() <= wr
        assert s >= min(1.0, jr / np.abs(u[:8]).max(), wr / np.abs(u[8:]).max()) * (1 - 1e-15)
    assert sv.rate_limit_scale(np.array([0.1, -0.2, 0.3]), 2, 1.0, 1.0) == 1.0


def _rate_limit_scale_numpy(u, n, joint_rate, wheel_rate):
    """The factor as first written, with numpy reductions: the reference of the Python-float version."""
    import math

    a = np.abs(u)
    jp = float(a[:n].max()) if n else 0.0
    wp = float(a[n:].max()) if a.shape[0] > n else 0.0
    if jp <= joint_rate and wp <= wheel_rate:
        return 1.0
    s = min(1.0, joint_rate / jp if jp > joint_rate else 1.0, wheel_rate / wp if wp > wheel_rate else 1.0)
    for _ in range(4):
        if jp * s > joint_rate or wp * s > wheel_rate:
            s = math.nextafter(s, 0.0)
    return s


def test_rate_limit_scale_equals_the_numpy_reductions_exactly(rng):
    for j in range(3000):
        m, n = (16, 8) if j % 3 else (int(rng.integers(1, 20)), int(rng.integers(0, 20)))
        n = min(n, m)
        u = rng.normal(size=m) * rng.uniform(0.1, 50.0)
        jr, wr = rng.uniform(0.1, 3.0), rng.uniform(1.0, 30.0)
        assert sv.rate_limit_scale(u, n, jr, wr) == _rate_limit_scale_numpy(u, n, jr, wr)


def test_supervise_is_pure():
    ctx = sv.Context.from_build(paper())
    st = replace(sv.initial_state(ctx), mode=3, lifted=ctx.table.lifted[3], submitted=1)
    inp = inputs(ctx, 1.9, sel=None)
    before = (st.mode, st.k, st.submitted, st.lifted.copy(), st.u.copy())
    a = sv.supervise(ctx, st, inp)
    b = sv.supervise(ctx, st, inp)
    assert (st.mode, st.k, st.submitted) == before[:3]
    np.testing.assert_array_equal(st.lifted, before[3])
    np.testing.assert_array_equal(st.u, before[4])
    np.testing.assert_array_equal(a[0].u, b[0].u)
    assert a[2] == b[2] and a[1].submitted == b[1].submitted == 2
    with pytest.raises(ValueError):
        a[1].lifted[0] = True  # the state's arrays are read-only


def test_lead_must_be_shorter_than_the_period():
    with pytest.raises(ValueError, match="selection_lead_s"):
        sv.Context.from_build(paper(realtime={"selection_lead_s": 1.0}))


# ------------------------------------------------------------------ stability at t_k (the selector)

def test_selection_rejects_modes_unstable_at_t_k():
    """Previous controller, full table, t_2 of the paper scenario: modes lifting {1,2,...} have a 1.1 mm margin at
    the start pose although every later check instant is stable; the selector must not pick them (the tick's
    guard would ground every axis for the whole period)."""
    b = paper()
    rec = []
    simulate(b, "previous", "full", duration=2.0, record=rec)
    pred, cur = rec[-1]
    assert pred.t_k == 2.0
    ctx = sv.Context.from_build(b, modes="full")
    tab = ctx.table
    wd, wdd = pred.trajectory(pred.t_k)
    m0 = control_step(b, "previous", pred.t_k, pred.t_k, pred.w, pred.phi, tab.rows, wd, wdd, pred.obstacles,
                      margin=True).margin
    need = b.stability.margin_m + b.stability.selection_cushion_m
    cand = np.arange(len(tab))
    _, stable, _, _ = predict_costs(b, tab, cand, pred, "previous")
    low = m0 <= need
    assert low[1:].any(), "the case: lifted modes below the margin at t_k"
    assert not stable[low].any()
    sel = select_mode(b, tab, pred, current=cur, controller="previous")
    assert not sel.fallback and m0[sel.index] > need


# ------------------------------------------------------------------ lock-step: simulator path == daemon path

class ReplayBus:
    """A BusPort whose feedback is set by the test (phi exactly, no CAN quantisation); keeps every command."""

    def __init__(self, build):
        self.n, self.n_w = build.n, build.n_w
        self.phi = np.full(self.n, np.nan)
        self.commands = []

    def open(self, now):
        pass

    def read(self, now):
        n = self.n
        return BusReading(phi=self.phi.copy(), phi_dot=np.zeros(n), rho=np.zeros(self.n_w), rho_dot=np.zeros(self.n_w),
                          pitch=["grounded"] * n, feedback_age=np.zeros(n), node_state=["OPERATIONAL"] * n)

    def write(self, cmd, tick, now):
        self.commands.append(cmd)

    def estop(self, now=None):
        pass

    def reset(self, now=None):
        pass

    def close(self):
        pass


@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_lockstep_simulator_and_daemon_give_identical_commands(controller):
    """The same poses, feedback phi, obstacles and (inline) selections through `amrd sim` and through the daemon
    on a SteppedClock: the commands agree bitwise at every tick, mode switches and rate limiting included."""
    from amrd.runtime.clock import SteppedClock, TiedWallClock
    from amrd.runtime.daemon import Daemon

    b = paper(limits={"joint_rate": 0.4}, control={"controller": controller},
              realtime={"selection_worker": "inline", "freeze_gc": False})
    dt = 1.0 / b.rate_hz
    sim_est = VelocityEstimator()

    def obstacle(t):  # the paper's obstacle, its velocity estimated from the samples as the daemon does
        pos = paper_obstacle(t)[0]
        return pos, sim_est.update(t, pos)

    run = simulate(b, controller, "reduced", duration=3.5, obstacle=obstacle)
    ser = run.series
    T = len(ser["t"])
    assert run.summary["stop_reason"] is None and T == 350
    assert run.summary["mode_switches"] >= 2 and run.summary["rate_limited_steps"] >= 10  # the case is not trivial

    bus, net, clock = ReplayBus(b), NullNet(), SteppedClock(0.0)
    wall = TiedWallClock(clock)  # the pose stream's time contract: capture time in UNIX seconds
    d = Daemon(b, clock=clock, bus_port=bus, net_port=net, wall_clock=wall)
    try:
        d.open()
        for i in range(T):
            clock.set(i * dt)
            bus.phi = ser["phi"][i].copy()
            net.put_pose({"seq": i + 1, "stamp": wall.now(), "w": [float(x) for x in ser["w"][i]]})
            net.put_obstacles({"seq": i + 1, "stamp": wall.now(),
                               "obstacles": [{"p": [float(x) for x in p]} for p in ser["obstacles"][i]]})
            if i == 0:
                assert d.handle_command("trajectory", b'{"type": "paper"}')
                assert d.handle_command("start", b"{}")
            d.tick()
            assert d.state == "RUNNING", (i, d.stop_reason, d.fault_reason)
        cmds = bus.commands
        assert len(cmds) == T
        u_d = np.array([np.concatenate((c.yaw_rate, c.wheel_rate)) for c in cmds])
        lift_d = np.array([c.lift for c in cmds])
        diff = np.abs(u_d - ser["u"]).max(axis=1)
        assert diff.max() == 0.0, (np.flatnonzero(diff > 1e-12)[:5], diff.max())
        np.testing.assert_array_equal(lift_d, ser["pitch"])  # the lift requests, sequenced around t_k
        assert (ser["pitch"] != ser["lifted"]).any()  # ... which is not the mode alone
        assert d.counters["mode_switches"] == run.summary["mode_switches"]
        assert d.counters["rate_limited_ticks"] == run.summary["rate_limited_steps"]
    finally:
        d.close()


# ------------------------------------------------------------------ the lift sequence (step 10)

def _at_mode(ctx, k, mode):
    return replace(sv.initial_state(ctx), k=k, submitted=k + 1, mode=mode, lifted=ctx.table.lifted[mode])


def test_centred_lift_sequence_moves_changing_axes_half_a_transition_early():
    ctx = sv.Context.from_build(paper())
    assert ctx.lift_sequence == "centred" and ctx.lift_lead == pytest.approx(ctx.pitch_transition_s / 2)
    ctx = replace(ctx, stability_on=False)  # the straight body at W0 cannot hold lift{1,2,3}: see the next test
    tab = ctx.table
    a, b = 1, 2  # two reduced-table modes lifting different adjacent pairs
    assert (tab.lifted[a] != tab.lifted[b]).any()
    st = _at_mode(ctx, 1, a)
    t_next = 2.0
    before = t_next - ctx.lift_lead - 0.02
    inside = t_next - ctx.lift_lead + 0.01
    assert sv.pitch_window(ctx, st, before) is None and sv.pitch_window(ctx, st, inside) == 2
    cmd, _, _ = sv.supervise(ctx, st, replace(inputs(ctx, before), next_selection=result(b)))
    np.testing.assert_array_equal(cmd.pitch, tab.lifted[a])  # outside the window: the mode in force
    cmd, _, ev = sv.supervise(ctx, st, replace(inputs(ctx, inside), next_selection=result(b)))
    np.testing.assert_array_equal(cmd.pitch, tab.lifted[b])  # inside: the next mode's pitch, early
    np.testing.assert_array_equal(cmd.lifted, tab.lifted[a])  # the rows stay the current mode's until t_k
    cmd, _, _ = sv.supervise(ctx, st, inputs(ctx, inside))  # result not there yet: nothing moves early
    np.testing.assert_array_equal(cmd.pitch, tab.lifted[a])


def test_at_switch_sequence_moves_nothing_early():
    ctx = sv.Context.from_build(paper(control={"lift_sequence": "at_switch"}))
    st = _at_mode(ctx, 1, 1)
    assert sv.pitch_window(ctx, st, 1.99) is None
    cmd, _, _ = sv.supervise(ctx, st, replace(inputs(ctx, 1.99), next_selection=result(2)))
    np.testing.assert_array_equal(cmd.pitch, ctx.table.lifted[1])


def test_early_lift_skipped_when_both_modes_lifted_would_be_unstable():
    from amrd.model.stability import stability_margin

    ctx = sv.Context.from_build(paper())
    tab = ctx.table
    m = float(stability_margin(ctx.build, W0, np.zeros(ctx.build.n), tab.lifted[3]))  # grounded now, lift{3,4} next
    t = 2.0 - ctx.lift_lead + 0.01
    strict = replace(ctx, stability_margin_m=m + 0.001)  # both-lifted support below the demanded margin
    st = _at_mode(strict, 1, 0)
    cmd, _, ev = sv.supervise(strict, st, replace(inputs(strict, t), next_selection=result(3)))
    assert not (cmd.pitch & ~st.lifted).any()  # no axis lifted early
    assert "lift_sequence" in kinds(ev)
    loose = replace(ctx, stability_margin_m=m - 0.001)
    cmd, _, ev = sv.supervise(loose, st, replace(inputs(loose, t), next_selection=result(3)))
    np.testing.assert_array_equal(cmd.pitch, tab.lifted[3])
    assert "lift_sequence" not in kinds(ev)


def test_skipped_early_lift_is_decided_every_tick_and_reported_once_per_window():
    from amrd.model.stability import stability_margin

    ctx = sv.Context.from_build(paper())
    tab = ctx.table
    m = float(stability_margin(ctx.build, W0, np.zeros(ctx.build.n), tab.lifted[3]))
    strict = replace(ctx, stability_margin_m=m + 0.001)
    st = _at_mode(strict, 1, 0)
    t0 = 2.0 - strict.lift_lead + 0.002
    reports = []
    for i in range(5):  # five ticks of the window before t_2, each skipping the early lift
        cmd, st, ev = sv.supervise(strict, st, replace(inputs(strict, t0 + 0.004 * i), next_selection=result(3)))
        assert not (cmd.pitch & ~tab.lifted[0]).any()  # skipped on every tick, not only the reported one
        reports += [e for e in ev if e.kind == "lift_sequence"]
    assert len(reports) == 1 and reports[0].detail["k"] == 2 and "before t_2" in reports[0].msg
    assert st.lift_skip_reported == 2
    # the next window (t_3) reports its own skip again
    st = replace(st, k=2, submitted=3)
    cmd, st, ev = sv.supervise(strict, st, replace(inputs(strict, t0 + 1.0), next_selection=result(3)))
    assert [e.detail["k"] for e in ev if e.kind == "lift_sequence"] == [3]


def test_the_windows_plan_is_made_once_and_equals_the_lift_sequence_on_every_tick():
    from amrd.control.lift_sequence import pitch_commands

    ctx = sv.Context.from_build(paper())
    tab = ctx.table
    st = _at_mode(ctx, 1, 0)
    t_k = 2.0
    ticks = [t_k - ctx.lift_lead + 0.001 + 0.004 * i for i in range(5)]
    plans = [sv._pitch_plan(ctx, st, t, result(3)) for t in ticks]
    for t, (pitch, early, both) in zip(ticks, plans):
        ref = pitch_commands(st.lifted, tab.lifted[3], t, t_k, ctx.pitch_transition_s, ctx.lift_sequence)
        np.testing.assert_array_equal(pitch, ref)
        np.testing.assert_array_equal(early, ref & ~st.lifted)
        np.testing.assert_array_equal(both, st.lifted | ref)
        assert not pitch.flags.writeable and not early.flags.writeable and not both.flags.writeable
    assert all(p is plans[0] for p in plans)  # made on the first tick, kept
    # another next mode, another current lifted set, another context: each makes its own plan
    other = sv._pitch_plan(ctx, st, ticks[1], result(5))
    np.testing.assert_array_equal(other[0], tab.lifted[5])
    st2 = _at_mode(ctx, 1, 3)
    np.testing.assert_array_equal(sv._pitch_plan(ctx, st2, ticks[1], result(5))[1], tab.lifted[5] & ~tab.lifted[3])
    loose = replace(ctx, stability_on=False)
    assert sv._pitch_plan(loose, st, ticks[1], result(3))[2] is None  # no margin wanted without the guard
    assert sv._pitch_plan(ctx, st, t_k - ctx.lift_lead - 0.01, result(3)) is None  # before the window


def test_sim_models_the_pitch_transition_and_centred_halves_the_support_mismatch():
    on = simulate(paper(), duration=6.0).summary
    off = simulate(paper(control={"lift_sequence": "at_switch"}), duration=6.0).summary
    assert on["mode_switches"] >= 3 and off["mode_switches"] >= 3
    assert 0.0 < on["support_mismatch_s"] < 0.6 * off["support_mismatch_s"], (on["support_mismatch_s"],
                                                                               off["support_mismatch_s"])
    assert on["stability_margin_min_physical_m"] > 0.0
