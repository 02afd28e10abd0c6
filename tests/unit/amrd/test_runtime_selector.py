"""Mode selection off the control thread: same result from every worker, handed over at t_k,
deterministic in lock-step with `selection_wait`, late results and a dead worker handled."""
import numpy as np
import pytest

from amrd.control.selection import Prediction
from amrd.control.trajectory import paper_trajectory
from amrd.model.modes import mode_table
from amrd.runtime.selector import Selector
from amrd.testing.lockstep import LockStep, standin_build as make_build


def pred(b):
    return Prediction(1.0, np.array([0.01, 0.0, np.pi]), np.zeros(b.n), paper_trajectory(),
                      np.array([[-0.3, -0.09]]), np.array([[0.0, 0.01]]))


def selections(b, workers) -> dict:
    """{worker: (index, fallback, lifted)} of one submission to a selector of each kind."""
    t = mode_table(b)
    results = {}
    for worker in workers:
        s = Selector(b, t, b.controller, worker)
        s.start()
        try:
            assert s.worker == worker
            s.submit(1, pred(b), np.zeros(b.n, dtype=bool))
            r = s.take(1, wait=30.0)
            assert r is not None
            results[worker] = (r.index, r.fallback, r.lifted.tolist())
            assert s.take(1) is None  # taken once
        finally:
            s.close()
    return results


def test_every_worker_in_process_gives_the_same_selection():
    """inline and thread here; the process worker: tests/system/test_selector_process.py."""
    results = selections(make_build(), ("inline", "thread"))
    assert results["inline"] == results["thread"]


def run_scenario(worker, ticks=450, wait=True):
    b = make_build(worker=worker, realtime={"selection_wait": wait})
    h = LockStep(b)
    try:
        h.step(3)
        h.cmd("trajectory", {"type": "paper"})
        h.apply("start")
        modes = []
        submits = []
        h.d.selector.on_submit.append(lambda seq, p: submits.append((seq, h.clock.now() - h.d.t_start, p.t_k)))
        for i in range(ticks):
            h.net.put_obstacles({"seq": i, "stamp": 0.0,
                                 "obstacles": [{"id": "o", "p": [-0.3, 0.01 * (h.clock.now() - h.d.t_start) - 0.1], "vel": None}]})
            h.step(1)
            modes.append(h.d.mode)
        return modes, submits, h.d
    finally:
        h.close()


def check_lockstep_against_inline(worker):
    """The same decisions as inline, submitted at t_k - lead, no late result, some switches."""
    m_inline, _, _ = run_scenario("inline")
    m_w, sub_w, d2 = run_scenario(worker)
    assert m_inline == m_w  # same decisions wherever the selection runs
    assert d2.sel_late == 0 and d2.sel_count >= 3
    lead, period = d2.lead, d2.period
    for seq, t_sub, t_k in sub_w:
        assert t_k == pytest.approx(seq * d2.build.dT)
        assert t_k - lead - 1e-9 <= t_sub < t_k - lead + period + 1e-9  # submitted at t_k - lead
    assert len(set(m_w)) > 1  # the obstacle makes it switch


def test_lockstep_deterministic_and_submitted_before_tk():
    """The thread worker here; the process worker: tests/system/test_selector_process.py."""
    check_lockstep_against_inline("thread")


def test_late_result_keeps_mode_and_is_counted():
    b = make_build()
    h = LockStep(b)
    try:
        h.step(3)
        h.apply("start")
        h.d.selector.take = lambda seq, wait=0.0: None
        h.step(int(1.5 / h.d.period))
        assert h.d.sel_late >= 1 and h.d.mode == 0
        assert h.kinds("selection_late")
        assert h.d.state == "RUNNING"
    finally:
        h.close()


def test_observers_see_submit_and_take_and_never_cost_a_selection():
    b = make_build()
    s = Selector(b, mode_table(b), b.controller, "inline")
    seen = []
    s.on_submit += [lambda seq, p: seen.append(("submit", seq, p.t_k)), lambda seq, p: 1 / 0]
    s.on_take.append(lambda seq, r: seen.append(("take", seq, r is not None)))
    s.submit(1, pred(b), np.zeros(b.n, dtype=bool))
    assert s.take(1) is not None  # the raising observer did not lose the result
    assert seen == [("submit", 1, 1.0), ("take", 1, True)] and s.observer_errors == 1
    assert s.worker_pid is None  # no worker process


def test_paused_selector_drops_submissions_so_t_k_keeps_the_mode():
    b = make_build()
    h = LockStep(b)
    try:
        h.step(3)
        h.cmd("trajectory", {"type": "paper"})
        h.apply("start")
        h.d.selector.paused = True
        h.step(int(2.5 / h.d.period))
        assert h.d.sel_late >= 2 and h.d.sel_count == 0 and h.d.mode == 0
        assert h.d.state == "RUNNING"
    finally:
        h.close()


def test_selection_lead_must_be_below_dT():
    from amrd.build.config import ConfigError

    with pytest.raises(ConfigError, match="realtime.selection_lead_s"):
        make_build(realtime={"selection_lead_s": 1.0})
