"""amrd bench's robot rows: every configuration is a valid build with the placement the bench asks for, and a
HIL run's metrics become the row's figures (missed periods, the tick's share of the period, the verdicts)."""
from pathlib import Path

import yaml

from amrd.bench.robot import ROWS, row_build, summarize
from amrd.build.config import parse_build

SERVICE_REALTIME = parse_build(yaml.safe_load((Path(__file__).resolve().parents[3] / "systemd" / "amrd.yaml").read_text()),
                               "service").section("realtime")


def test_every_row_is_a_valid_build_with_its_rate_protocol_and_buses():
    for name, n, hz, fd, buses in ROWS:
        b = parse_build(row_build(n, hz, fd, buses), name)
        assert (b.n, b.rate_hz, bool(b.can.fd)) == (n, hz, fd)
        assert (len(b.can.buses) if b.can.buses else 1) == (2 if buses else 1)
        if buses:  # every node on exactly one bus
            ids = sorted(k for x in b.can.buses for k in x["nodes"])
            assert ids == list(range(1, n + 1))
        rt = b.section("realtime")
        assert rt["sched_fifo_priority"] > 0 and rt["selection_nice"] == 10
        # the service's own build locks its memory: the rows measure the tick the robot gets
        assert rt["lock_memory"] is True and rt["lock_memory"] == SERVICE_REALTIME["lock_memory"]


def test_summary_counts_overruns_and_skipped_against_every_period():
    m = {"ticks": 9990, "overruns": 4, "skipped": 10, "final_state": "RUNNING", "trips": [],
         "tick_us": {"p50": 300.0, "p99": 450.0, "max": 900.0}, "lateness_us": {"p50": 50.0, "p99": 90.0, "max": 200.0},
         "tick_split_us": {"n": 4096}, "cyclictest_us": {"p50": 60.0, "p99": 80.0, "max": 150.0}}
    r = summarize(m, 500.0)
    assert r["missed_fraction"] == 14 / 10000
    assert r["tick_p99_share"] == 450.0 / 2000.0
    assert r["targets"]["tick_p99_ok"] and not r["targets"]["missed_ok"]  # 22.5 % <= 25 %; 0.14 % > 0.1 %
    r100 = summarize({**m, "overruns": 0, "skipped": 0}, 100.0)
    assert r100["targets"]["tick_p99_ok"] and r100["targets"]["missed_ok"]  # 4.5 % <= 5 %


def test_the_nodes_run_apart_from_the_loops_cpu_unless_asked_otherwise():
    import os

    from amrd.bench.robot import nodes_cpus

    cpus = sorted(os.sched_getaffinity(0))
    loop_cpu = parse_build(row_build(*ROWS[0][1:]), "row").section("realtime")["cpu_affinity"]
    apart = nodes_cpus(True)
    if len(cpus) > 1:
        assert apart == [cpus[-1]] and not set(apart) & set(loop_cpu)
    else:
        assert apart == []  # one CPU: nowhere else to put them
    assert nodes_cpus(False) == []


def test_a_row_that_stopped_names_its_trips_as_the_run_attributed_them():
    from amrd.bench.robot import trips_text

    assert trips_text([]) == "" and trips_text(None) == ""
    text = trips_text([(12.34, "host_stall"), (40.0, None)])
    assert text == " after trips at 12.3 s (host_stall), 40.0 s (unattributed)"


def test_the_header_says_what_the_hosts_caches_did_before_and_after_the_rows(capsys):
    from amrd.bench.robot import print_robot

    def cc(cold):
        return {"cpu": 0, "samples": 5, "step": {"warm": {"p50": 10.0, "p99": 20.0},
                                                 "sleep_10ms": {"p50": cold, "p99": cold, "cold_over_warm": cold / 10.0}}}

    print_robot({"seconds": 1.0, "rows": {}, "loop_cpu": 0, "nodes_cpus": [1],
                 "cold_cache": {"before": cc(230.0), "after": cc(120.0)}})
    out = capsys.readouterr().out
    assert "host caches before the rows" in out and "host caches after the rows" in out
    assert "sleep 10ms 230 (x23)" in out and "sleep 10ms 120 (x12)" in out
