"""Commissioning's pitch times: a try off the build's time is measured again and the shortest kept (a late
tick, frame or plant step only lengthens a try), so real-time jitter makes no finding and a slow servo still
does, with every try named."""
from types import SimpleNamespace

from amrd.build.config import load_build
from amrd.commission import analysis
from amrd.commission.procedure import MotionLimits, Procedure, Result, SegmentMeasure

B = load_build("paper-n8")  # 100 Hz, limits.pitch_transition_s 0.15 s


def measure(lifts, grounds, retries=2):
    """SegmentMeasure of node 1 whose successive lift / ground tries take `lifts` / `grounds` [s]."""
    proc = Procedure(B, SimpleNamespace(rate_hz=B.rate_hz), limits=MotionLimits(pitch_retries=retries))
    seq = {True: iter(lifts), False: iter(grounds)}
    proc._pitch = lambda nid, lift, target: next(seq[lift])
    sm = SegmentMeasure(1, 0.0)
    proc._pitch_pairs(1, sm)
    return sm


def pitch_findings(sm):
    disc = {nid: {"state": "PRE_OPERATIONAL", "version": 1, "n_wheels": 1, "heartbeats": 2} for nid in B.node_ids}
    segs = {nid: SegmentMeasure(nid, 0.0, lift_s=0.16, ground_s=0.16) for nid in B.node_ids}
    segs[1] = sm
    out = analysis.analyse(B, Result(disc, segs, False))
    return [f for f in out["findings"] if f["kind"].startswith("pitch")]


def test_on_time_is_measured_once():
    sm = measure([0.16], [0.16])
    assert sm.lift_tries == [0.16] and sm.ground_tries == [0.16] and (sm.lift_s, sm.ground_s) == (0.16, 0.16)
    assert pitch_findings(sm) == []


def test_one_late_try_is_measured_again_and_makes_no_finding():
    """One ground try four periods late (0.19 s for 0.15 s) on a loaded host."""
    sm = measure([0.16, 0.16], [0.19, 0.16])
    assert sm.ground_tries == [0.19, 0.16] and sm.ground_s == 0.16 and sm.lift_s == 0.16
    assert pitch_findings(sm) == []
    without = measure([0.16], [0.19], retries=0)  # the same try, not measured again: a false finding
    assert [f["kind"] for f in pitch_findings(without)] == ["pitch_time"]


def test_the_window_is_one_period_wider_on_the_long_side():
    """The measurement ends at the first Sync whose Feedback shows the new state: up to one period long by
    construction (a CI run measured 0.170 s in all three tries of a 0.15 s servo at 100 Hz), never short."""
    T, rate = B.pitch_transition_s, B.rate_hz  # 0.15 s, 100 Hz: tolerance 0.02 s
    assert not analysis.pitch_time_off(T, 0.170, rate) and not analysis.pitch_time_off(T, 0.179, rate)
    assert analysis.pitch_time_off(T, 0.182, rate) and analysis.pitch_time_off(T, 0.128, rate)
    assert not analysis.pitch_time_off(T, 0.131, rate) and not analysis.pitch_time_off(T, None, rate)


def test_a_slow_servo_is_found_after_every_try_with_each_named():
    sm = measure([0.31, 0.30, 0.32], [0.30, 0.33, 0.31])
    assert len(sm.lift_tries) == 3 and (sm.lift_s, sm.ground_s) == (0.30, 0.30)
    f = pitch_findings(sm)
    assert [x["kind"] for x in f] == ["pitch_time", "pitch_time"] and all(x["value"] == 0.30 for x in f)
    assert "the shortest of 3 tries: 0.310, 0.300, 0.320 s" in f[0]["text"], f[0]


def test_a_timeout_is_not_retried():
    sm = measure([None], [0.16])
    assert sm.lift_tries == [None] and sm.lift_s is None
    assert [x["kind"] for x in pitch_findings(sm)] == ["pitch_timeout"]


def test_the_time_bound_covers_the_retries():
    m = SimpleNamespace(rate_hz=B.rate_hz)
    once = Procedure(B, m, limits=MotionLimits(pitch_retries=0)).max_duration_s()
    thrice = Procedure(B, m, limits=MotionLimits(pitch_retries=2)).max_duration_s()
    pitch = 1.0  # pitch_timeout: max(1 s, 5 x 0.15 s)
    assert abs((thrice - once) - B.n * 2 * 2 * pitch) < 1e-6
