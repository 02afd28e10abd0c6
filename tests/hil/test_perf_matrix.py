"""hil.studies.perf_matrix: the classic/FD x in-process/cross-process table from the runs' JSON documents."""
from __future__ import annotations

import json

from hil.studies import perf_matrix as pm


def _hil_doc(tx_frames: int, syncs: int, trips=None) -> dict:
    return {"lateness_us": {"p50": 50.2, "p99": 441.0, "max": 27856.0},
            "cyclictest_us": {"p50": 91.0, "p99": 7202.0, "max": 31616.0},
            "pose_to_can_us": {"p50": 1740.4, "p99": 12126.0},
            "sync_interval_us": {"p50": 10001.0, "p99": 14174.0}, "command_age_us": {"p99": 407.0},
            "feedback_age_us": {"p99": 9115.0}, "ticks": syncs, "overruns": 7, "skipped": 17,
            "frames": {"nodes_rx": tx_frames, "nodes_tx": 8 * syncs + syncs // 10, "syncs": syncs, "node_timeouts": 0},
            "final_state": "RUNNING" if not trips else "STOPPED", "trips_by_cause": trips or {}}


def test_hil_rows_frames_per_tick_and_trips_by_cause():
    r = pm.hil_rows(_hil_doc(tx_frames=2000, syncs=2000, trips={"host_stall": 2, "pose stale": 1}))
    assert r["frames per tick, daemon sends / receives"] == "1.0 / 8.1"
    assert r["trips by cause"] == "2 host_stall, 1 pose stale"
    assert r["final state"] == "STOPPED"
    assert r["lateness p50 / p99 / max [µs]"] == "50 / 441 / 27856"
    assert pm.hil_rows(_hil_doc(9000, 1000))["trips by cause"] == "0"


def test_hil_table_puts_a_failed_run_in_its_column():
    cells = {("classic", "in-process"): _hil_doc(9000, 1000), ("FD", "cross-process"): {"error": "exit 2: bad"}}
    t = pm.hil_table(cells).splitlines()
    assert t[0] == "| | classic, in-process | FD, cross-process |"
    row = next(x for x in t if x.startswith("| frames per tick"))
    assert row == "| frames per tick, daemon sends / receives | 9.0 / 8.1 | exit 2: bad |"


def test_bench_rows_verdicts_intervals_and_pairs():
    chk = {"vs_cyclictest": {"estimate": 1.21, "lo": 1.05, "hi": 1.4, "verdict": "PASS"},
           "selection_in_run": {"estimate": 0.03, "lo": -0.02, "hi": 0.12, "verdict": "UNDECIDED"}}
    rate = {"active": {"loop_p99_us": {"median": 812.0}, "cyclictest_p99_us": {"median": 700.0}, "states": ["RUNNING"]},
            "inactive": {"loop_p99_us": {"median": 790.0}, "states": ["RUNNING"]},
            "sequential": {"checks": chk}, "pairs_run": 6}
    doc = {"loop": {"100hz": rate, "500hz": rate}, "pose_to_can_us": {"100hz_active": {"p50": 5100.0, "p99": 9900.0}}}
    r = pm.bench_rows(doc)
    assert r["100 Hz active p99 / cyclictest: estimate [90 % CI], verdict"] == "1.21 [1.05, 1.40] PASS"
    assert r["100 Hz selection effect (in-run): estimate [90 % CI], verdict"] == "+3 % [-2 %, +12 %] UNDECIDED"
    assert r["500 Hz pairs run"] == "6" and r["100 Hz pose→CAN p50 / p99, first active run [µs]"] == "5100 / 9900"
    assert "error" in pm.bench_rows({"loop": {"skipped": "--skip-loop"}})


def test_argv_child_priority_only_for_the_cross_process_nodes():
    thread = pm.hil_argv(["--can-fd"], ["--nodes", "thread"], 20, "b.yaml", 70)
    proc = pm.hil_argv([], ["--nodes", "process"], 20, None, 70)
    assert "--child-priority" not in thread and thread[-2:] == ["--build", "b.yaml"] and "--can-fd" in thread
    assert proc[-2:] == ["--child-priority", "70"]
    assert pm.bench_argv(["--can-fd"], 6)[-3:] == ["--can-fd", "--loop-pairs", "6"]


def test_from_a_saved_file_prints_the_tables_and_a_bad_file_is_one_line(tmp_path, capsys):
    f = tmp_path / "m.json"
    f.write_text(json.dumps({"load_before": "5.1 4.0 3.2", "load_after": "6.0 5.0 4.0",
                             "hil": {"classic | in-process": _hil_doc(9000, 1000)}, "bench": {}}))
    assert pm.main(["--from", str(f)]) == 0
    out = capsys.readouterr().out
    assert "load average before: 5.1 4.0 3.2" in out and "| classic, in-process |" in out
    assert pm.main(["--from", str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("perf_matrix: --from") and len(err.splitlines()) == 1

