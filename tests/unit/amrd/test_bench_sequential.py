"""The loop bench's sequential verdict (amrd.bench.sequential, pure): pairs are added until the bootstrap
interval is on one side of the threshold, else UNDECIDED at the maximum."""
import math

import numpy as np
import pytest

from amrd.bench import sequential as sq


def test_bootstrap_interval_brackets_the_median_and_is_reproducible():
    rng = np.random.default_rng(3)
    pairs = list(zip(rng.uniform(0.5, 0.9, 12), rng.uniform(0.5, 0.9, 12)))
    ci = sq.bootstrap_ci(pairs, sq.stat_vs_cyclictest)
    assert ci["lo"] <= ci["estimate"] <= ci["hi"] and ci["pairs"] == 12 and ci["level"] == 0.9
    assert ci["estimate"] == pytest.approx(float(np.median([a for a, _ in pairs])))
    assert sq.bootstrap_ci(pairs, sq.stat_vs_cyclictest) == ci  # its own seed: same runs, same interval
    assert 0.5 <= ci["lo"] and ci["hi"] <= 0.9


def test_verdict_needs_the_whole_interval_on_one_side():
    assert sq.verdict({"lo": 0.6, "hi": 1.4}, 1.5, strict=False) == "PASS"
    assert sq.verdict({"lo": 0.6, "hi": 1.5}, 1.5, strict=False) == "PASS"  # <= 1.5
    assert sq.verdict({"lo": 0.6, "hi": 1.5}, 1.5, strict=True) is None  # < needs below
    assert sq.verdict({"lo": 1.6, "hi": 2.0}, 1.5, strict=False) == "FAIL"
    assert sq.verdict({"lo": 1.2, "hi": 1.8}, 1.5, strict=False) is None
    assert sq.verdict({"lo": None, "hi": None}, 1.5, strict=False) is None


def fake_runner(active_ratio, inactive_ratio, noise=0.0, seed=0, in_run=0.0, in_run_noise=0.0):
    """Runs with the given p99 / cyclictest ratios; an active run also has its in-run change `in_run`."""
    rng = np.random.default_rng(seed)
    log = []

    def run(active):
        r = (active_ratio if active else inactive_ratio) * (1.0 + noise * rng.standard_normal())
        log.append(active)
        out = {"active": active, "ratio_p99_vs_cyclictest": r}
        if active:
            out["in_selection"] = {"change": in_run + in_run_noise * rng.standard_normal()}
        return out
    return run, log


def test_clear_pass_stops_at_min_pairs_in_abba_order():
    run, log = fake_runner(0.7, 0.72, noise=0.05, in_run=0.01, in_run_noise=0.01)
    seq = sq.Sequential(min_pairs=4, max_pairs=16)
    runs = sq.run_sequential(run, seq)
    assert len(runs) == 8  # decided at the first look allowed
    assert log == [False, True, True, False, False, True, True, False]  # ABBA
    res = seq.result()
    assert res["checks"]["vs_cyclictest"]["verdict"] == "PASS" and res["checks"]["vs_cyclictest"]["pairs"] == 4
    assert res["checks"]["vs_cyclictest"]["hi"] <= 1.5
    assert res["checks"]["selection_in_run"]["verdict"] == "PASS" and res["checks"]["selection_in_run"]["hi"] < 0.10
    # the between-run figure is reported over the same pairs, for information
    assert res["reported"]["selection_change"]["pairs"] == 4 and res["reported"]["selection_change"]["verdict"] == "PASS"


def test_clear_fail_is_fail_not_undecided():
    run, _ = fake_runner(2.4, 1.0, noise=0.05, in_run=0.5, in_run_noise=0.05)
    seq = sq.Sequential(min_pairs=4, max_pairs=16)
    sq.run_sequential(run, seq)
    res = seq.result()
    assert res["checks"]["vs_cyclictest"]["verdict"] == "FAIL" and res["checks"]["vs_cyclictest"]["lo"] > 1.5
    assert res["checks"]["selection_in_run"]["verdict"] == "FAIL" and res["checks"]["selection_in_run"]["lo"] >= 0.10
    assert res["reported"]["selection_change"]["verdict"] == "FAIL"


def test_figure_spread_across_the_threshold_is_undecided_after_max_pairs():
    log = []

    def run(active):  # every condition's ratios alternate 1.1, 1.9: the median sits on 1.5 at every look
        log.append(active)
        out = {"active": active, "ratio_p99_vs_cyclictest": (1.1, 1.9)[((len(log) - 1) // 2) % 2]}
        if active:
            out["in_selection"] = {"change": 0.0}
        return out
    seq = sq.Sequential(min_pairs=4, max_pairs=10)
    runs = sq.run_sequential(run, seq)
    res = seq.result()["checks"]
    assert len(runs) == 20 and len(log) == 20  # every pair up to the maximum was run
    assert res["vs_cyclictest"]["verdict"] == sq.UNDECIDED
    assert res["vs_cyclictest"]["lo"] < 1.5 < res["vs_cyclictest"]["hi"] and res["vs_cyclictest"]["pairs"] == 10
    # no in-run effect: decided at the first look
    assert res["selection_in_run"]["verdict"] == "PASS" and res["selection_in_run"]["pairs"] == 4


def test_a_decided_check_keeps_its_verdict_while_pairs_run_for_the_other():
    # the ratio is clearly good; the in-run change straddles +10 % -> more pairs, the first verdict stays
    run, _ = fake_runner(0.8, 0.73, noise=0.3, seed=2, in_run=0.10, in_run_noise=0.05)
    seq = sq.Sequential(min_pairs=4, max_pairs=12)
    sq.run_sequential(run, seq)
    res = seq.result()["checks"]
    assert res["vs_cyclictest"]["verdict"] == "PASS" and res["vs_cyclictest"]["pairs"] == 4
    assert res["selection_in_run"]["pairs"] > 4


def test_runs_without_an_in_run_figure_never_pass_the_selection_check():
    run, _ = fake_runner(0.7, 0.7, noise=0.01)
    seq = sq.Sequential(min_pairs=4, max_pairs=6)

    def bare(active):
        r = run(active)
        r.pop("in_selection", None)
        return r
    runs = sq.run_sequential(bare, seq)
    res = seq.result()["checks"]
    assert len(runs) == 12 and res["selection_in_run"]["verdict"] == sq.UNDECIDED
    assert res["selection_in_run"]["estimate"] is None


def test_the_between_run_spread_does_not_hold_the_rule():
    # between runs the ratio spreads over a factor of 8 (as on the VM at 500 Hz), within each run the
    # selection moves nothing: the rule stops at the first look, the wide between-run interval is reported
    run, _ = fake_runner(1.4, 1.4, noise=0.9, seed=5, in_run=0.0, in_run_noise=0.01)
    seq = sq.Sequential(checks={"selection_in_run": sq.LOOP_CHECKS["selection_in_run"]}, min_pairs=4, max_pairs=16)
    runs = sq.run_sequential(run, seq)
    res = seq.result()
    assert len(runs) == 8 and res["checks"]["selection_in_run"]["verdict"] == "PASS"
    rep = res["reported"]["selection_change"]
    assert rep["pairs"] == 4 and rep["hi"] - rep["lo"] > 0.2


def test_pairs_skip_runs_without_a_ratio():
    runs = [{"active": False, "ratio_p99_vs_cyclictest": 1.0}, {"active": True, "ratio_p99_vs_cyclictest": None},
            {"active": True, "ratio_p99_vs_cyclictest": 0.8, "in_selection": {"change": 0.04}},
            {"active": False, "ratio_p99_vs_cyclictest": 0.9},
            {"active": False, "ratio_p99_vs_cyclictest": 0.9}]  # the last one has no partner yet
    assert sq.pairs_of(runs) == [(0.8, 0.9, 0.04)]
    runs[2].pop("in_selection")
    (a, b, c), = sq.pairs_of(runs)
    assert (a, b) == (0.8, 0.9) and math.isnan(c)


def _bench_run(hz, active, seconds, load_block_s=None, fd=False):
    """One run's figures as run_daemon reports them, without a daemon."""
    cy = 100.0
    loop = 70.0 if active else 68.0
    return {"active": active, "state": "RUNNING", "ticks": int(seconds * hz), "overruns": 0, "skipped": 0,
            "selections": 5 if active else 0, "selection_late": 0, "selection_last_ms": 9.0,
            "lateness_us": {"p50": 20.0, "p99": loop, "max": loop, "n": 100},
            "cyclictest_us": {"p50": 10.0, "p99": cy, "max": cy, "n": 100}, "ratio_p99_vs_cyclictest": loop / cy,
            "tick_us": {"p50": 1.0, "p99": 2.0, "max": 3.0}, "pose_to_can_us": {"p50": 1, "p99": 2, "max": 3, "n": 4},
            "realtime": {}, "placement": {"ok": True, "control_thread": [], "worker": []}, "cyclictest_cpu": 1,
            "in_selection": {"n_in": 40, "n_out": 460, "p50_in_us": 21.0, "p50_out_us": 20.0, "max_in_us": 70.0,
                             "p99_out_us": 69.0, "p99_all_us": 70.0, "change": 70.0 / 69.0 - 1.0, "exceed": 1,
                             "selections": 5, "worker_ms_median": 9.0} if active else None}


def test_bench_loop_reports_sequential_verdicts_intervals_and_pairs(capsys):
    from amrd.bench.loop import _bench_loop
    from amrd.bench.report import checks, print_report

    lp = _bench_loop(False, None, run=_bench_run)
    assert lp["method"]["min_pairs"] == 4 and lp["method"]["max_pairs"] == 16
    for hz in ("100hz", "500hz"):
        assert lp[hz]["pairs_run"] == 4 and len(lp[hz]["runs"]) == 8
        assert lp[hz]["sequential"]["checks"]["vs_cyclictest"]["verdict"] == "PASS"
    doc = {"quick": False, "cpu": 1, "loop": lp, "pose_to_can_us": {"skipped": "test"}, "elapsed_s": 0.0}
    doc["checks"] = checks(doc)
    verdicts = [v for k, v in doc["checks"].items() if "bootstrap CI" in k]
    assert verdicts == ["PASS"] * 4
    print_report(doc)
    out = capsys.readouterr().out
    assert "90 % CI [0.70, 0.70] on 4 pairs (threshold 1.50) [PASS]" in out
    assert "4 pairs run" in out


def test_a_run_that_does_not_start_is_run_again_and_reported():
    from amrd.bench.loop import _bench_loop

    calls = []

    def flaky(hz, active, seconds, load_block_s=None, fd=False):
        calls.append((hz, active))
        if len(calls) == 3:
            raise RuntimeError("daemon not RUNNING after start: IDLE (start refused: faults: can_rx_overload)")
        return _bench_run(hz, active, seconds, load_block_s)
    lp = _bench_loop(False, None, run=flaky)
    assert lp["failed_runs"] == [{"hz": 100, "active": True, "error": "daemon not RUNNING after start: IDLE "
                                  "(start refused: faults: can_rx_overload)"}]
    assert lp["100hz"]["pairs_run"] == 4 and [r["active"] for r in lp["100hz"]["runs"][:4]] == [False, True, True, False]


def test_a_run_that_leaves_running_in_its_window_is_run_again_and_reported():
    """A 500 Hz run that faults mid-window (its active run then made no selection) is not a sample."""
    from amrd.bench.loop import _bench_loop

    calls = []

    def faulting(hz, active, seconds, load_block_s=None, fd=False):
        calls.append((hz, active, fd))
        r = _bench_run(hz, active, seconds, load_block_s)
        if hz == 500 and len([c for c in calls if c[0] == 500]) == 2:
            r.update(state="FAULT", stop_reason="CAN fault: can_rx_overload", selections=0)
        return r
    lp = _bench_loop(False, None, run=faulting, fd=None)
    assert lp["failed_runs"] == [{"hz": 500, "active": True,
                                  "error": "left RUNNING in the window: FAULT (CAN fault: can_rx_overload)"}]
    assert all(r["state"] == "RUNNING" for hz in ("100hz", "500hz") for r in lp[hz]["runs"])
    assert lp["500hz"]["pairs_run"] == 4
    # the protocol that carries each rate on the wire: classic at 100 Hz, FD at 500 Hz
    assert {(hz, fd) for hz, _, fd in calls} == {(100, False), (500, True)}
    assert lp["method"]["can_protocol"] == {"100hz": 1, "500hz": 2}


def test_protocol_for_a_rate_is_the_one_that_fits_the_wire():
    from amrd.bench.loop import protocol_for

    assert protocol_for(100) is False and protocol_for(147) is False  # classic: 8 nodes up to 147 Hz at 50 %
    assert protocol_for(150) is True and protocol_for(500) is True
