"""The supervisor's per-tick shortcuts equal what they replace: the finiteness test on Python floats, the
TickInputs / State / Command the tick builds without the dataclass constructors, and the selector's poll of
the worker's pipe."""
import math
import socket
from dataclasses import fields, replace
from multiprocessing.connection import Connection

import numpy as np

from amrd.build.config import load_build
from amrd.control import supervisor as sv
from amrd.control.trajectory import paper_trajectory
from amrd.runtime.selector import Selector
from amrd.sim.simulate import paper_obstacle


def test_finite_equals_numpy_isfinite(rng):
    specials = [math.nan, math.inf, -math.inf, 1.7e308, -1.7e308, 0.0, -0.0, 5e-324]
    for j in range(3000):
        m = int(rng.integers(0, 20))
        a = rng.normal(size=m) * 10.0 ** rng.uniform(-3, 3)
        for i in rng.integers(0, max(m, 1), size=int(rng.integers(0, 3))):
            if m:
                a[i] = specials[int(rng.integers(0, len(specials)))]
        assert sv._finite(a.tolist()) == bool(np.isfinite(a).all()), a
    assert sv._finite([1.7e308, 1.7e308])  # a sum that overflows from finite values: finite
    assert not sv._finite([math.inf, -math.inf])  # inf - inf: caught by the sum as well


def test_tick_inputs_equals_the_dataclass():
    obs, vel = paper_obstacle(0.3)
    args = dict(t=0.3, w=np.array([0.0, 0.0, np.pi]), phi=np.zeros(8), obstacles=obs, obstacle_vel=vel,
                trajectory=paper_trajectory(), obstacle_age=0.01, selection="s", next_selection="n",
                obstacle_radius=np.zeros(1))
    a = sv.tick_inputs(*args.values())
    b = sv.TickInputs(**args)
    for f in fields(sv.TickInputs):
        assert getattr(a, f.name) is getattr(b, f.name), f.name
    assert replace(a, t=0.4).t == 0.4 and a.t == 0.3


def test_the_ticks_state_and_command_set_every_field():
    """The tick's State and Command are built field by field (no constructor): a field added to the class must
    be set there too, with the value the constructor would give."""
    ctx = sv.Context.from_build(load_build("paper-n8"))
    st = replace(sv.initial_state(ctx), mode=3, lifted=ctx.table.lifted[3], k=1, submitted=1)
    obs, vel = paper_obstacle(1.5)
    cmd, nst, _ = sv.supervise(ctx, st, sv.TickInputs(t=1.5, w=np.array([0.0, 0.0, np.pi]), phi=np.zeros(8),
                                                      obstacles=obs, obstacle_vel=vel, trajectory=paper_trajectory()))
    assert not cmd.stopped
    assert set(vars(cmd)) == {f.name for f in fields(sv.Command)}
    assert set(vars(nst)) == {f.name for f in fields(sv.State)}
    ref = sv.Command(**{f.name: getattr(cmd, f.name) for f in fields(sv.Command)})
    for f in fields(sv.Command):
        assert getattr(ref, f.name) is getattr(cmd, f.name), f.name
    ref = sv.State(**{f.name: getattr(nst, f.name) for f in fields(sv.State)})
    for f in fields(sv.State):
        assert getattr(ref, f.name) is getattr(nst, f.name), f.name  # read-only arrays: shared, not copied
    assert not (nst.u.flags.writeable or nst.w_dot.flags.writeable or nst.lifted.flags.writeable)


def test_selector_poll_of_the_workers_pipe():
    b = load_build("paper-n8")
    sel = Selector(b, None, b.controller, "process")  # not started: the pipe is set by hand
    a, c = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    ours, theirs = Connection(a.detach()), Connection(c.detach())
    try:
        sel._conn = ours
        assert not sel._ready(0.0)
        theirs.send(("x", 1))
        assert sel._ready(0.0) and ours.poll(0.0)  # as Connection.poll
        assert ours.recv() == ("x", 1) and not sel._ready(0.01)
        theirs.close()
        assert sel._ready(0.0)  # the other end gone: readable, the recv raises EOFError (the worker lost)
    finally:
        sel._conn = None
        ours.close()


def test_the_early_lift_margin_in_the_laws_call_equals_support_margin(rng):
    """control_step(..., margin_lifted=) (kernel.step_one_early: the law and the early-lift check's margin in
    one compiled call) gives the law of control_step and the margin of support_margin, exactly."""
    from amrd.control.step import control_step, support_margin

    b = load_build("paper-n8")
    tab = sv.Context.from_build(b).table
    traj = paper_trajectory()
    for j in range(200):
        w = np.array([rng.normal(0, 0.1), rng.normal(0, 0.1), np.pi + rng.normal(0, 0.3)])
        phi = rng.normal(0, 0.4, size=b.n)
        mode = int(rng.integers(0, len(tab)))
        both = tab.lifted[mode] | (rng.random(b.n) < 0.3)
        w_d, wd_dot = traj(0.5 + j * 0.01)
        obs = np.array([[-0.3, rng.normal(0, 0.05)]])
        kw = dict(margin=bool(j % 2), radii=np.array([0.02 * (j % 3)]))
        ref = control_step(b, "smooth", 0.5, 0.0, w, phi, tab.rows[mode], w_d, wd_dot, obs, **kw)
        got = control_step(b, "smooth", 0.5, 0.0, w, phi, tab.rows[mode], w_d, wd_dot, obs, margin_lifted=both, **kw)
        for f in ("u", "w_dot", "s", "V", "d_min", "kappa", "margin"):
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
        m = support_margin(b, w, phi, both)
        assert got.margin_lifted == m or (math.isnan(m) and math.isnan(got.margin_lifted))
        assert ref.margin_lifted is None
