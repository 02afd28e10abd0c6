import functools
import inspect
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amrd.build.config import load_build

BUILDS = ("paper-n8", "snake-n8", "dual-n8")


@pytest.fixture(params=BUILDS)
def any_build(request):
    return load_build(request.param)


@pytest.fixture
def paper():
    return load_build("paper-n8")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def journal_logger_restored():
    """The daemon's journal logger (amrd.runtime.journal) as it was: no handlers, level and propagation reset."""
    from amrd.runtime import journal

    yield
    journal.unconfigure()  # a LineWriter's thread ended, what it held written
    log = logging.getLogger(journal.LOGGER)
    for h in list(log.handlers):
        log.removeHandler(h)
    log.setLevel(logging.NOTSET)
    log.propagate = True


# Tests that run the daemon or the HIL on the wall clock (deadlines, heartbeats, pose freshness) are marked
# `realtime`: every test of tests/system, and any other whose source names a real-time run (a subprocess alone,
# e.g. a compiler or cantools' command line, keeps no deadline). `make test` runs the real-time ones that are
# not shared (below) first, one at a time (the SocketCAN guest's set-up beside them at nice 19), then the
# others on two workers and the shared ones on two workers, so that no test's timing competes with another
# test for the CPU. A system module whose processes compute and exit (an installer, cantools, an import check) says so with `no_deadline`.
# A real-time test that measures no timing figure (amrctl round trips against a daemon, services, recordings,
# zenoh hardening) is also marked `realtime_shared`: it runs on the wall clock, with the daemon's own guards, but
# what it asserts holds with one other such test beside it, so those run on two workers (make test: with the
# SocketCAN guest beside them).
_REALTIME_WORDS = ("realtime", "--serve", "serve_robot", "served", "nodes=\"process\"", "\"--nodes\", \"process\"",
                   "Fleet", "fleet", "soak", "cyclictest", "run_amrd", "amrd_proc")


# The real-time modules whose tests assert states, replies, files and counts, never a timing figure (a rate, a
# latency, jitter, a pitch time); the others (perf, bench smoke, HIL real-time and attribution runs, xproc servo
# timing, commissioning, soak, the served HIL and the fleet, whose robots drive on the wall clock, and the e2e
# daemon, whose head must cover a distance in wall time: a 339 ms host stall beside the guest stopped it) run alone.
_SHARED_MODULES = frozenset({
    "test_amrctl.py", "test_amrctl_daemon.py", "test_amrctl_scripting.py", "test_bench_fd.py",
    "test_daemon_service.py", "test_foxglove.py", "test_fresh_process.py",
    "test_hardening_zenoh.py", "test_journal_service.py", "test_operator_consistency.py", "test_plot_mcap.py",
    "test_recording_durable.py", "test_run_checked_build.py", "test_selector_process.py",
    "test_selector_worker_faults.py", "test_soak_rss_series.py", "test_zenoh_acl_matrix.py", "test_zenoh_fifo.py",
    "test_zenoh_security.py",
})
# ... of which these share one daemon (or one set of them) per module: one worker runs all of the module's tests
_SHARED_ONE_WORKER = frozenset({"test_amrctl.py", "test_plot_mcap.py", "test_zenoh_acl_matrix.py"})


@functools.lru_cache(maxsize=None)
def _file_names_real_time(path: str) -> bool:
    """Whether the source file `path` holds any of the real-time words anywhere (a test function's source is a
    block of its file's lines: without the words in the file, no test of it has them); True if unreadable."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return True
    return any(w in text for w in _REALTIME_WORDS)


def _runs_in_real_time(item) -> bool:
    if item.get_closest_marker("no_deadline") is not None:
        return False
    if "system" in item.path.parts:
        return True
    fn = getattr(item, "function", None)
    if fn is None:
        return False
    fn = inspect.unwrap(fn)  # a hypothesis test: the function it wraps
    code = getattr(fn, "__code__", None)
    if code is not None and not _file_names_real_time(code.co_filename):
        return False  # the function's file names no real-time run: its source is not read
    try:
        src = inspect.getsource(fn)
    except (OSError, TypeError):
        src = ""
    return any(w in src for w in _REALTIME_WORDS)


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "starvation_excused: a real-time test whose robots drive on the wall clock: it must pass, unless the host "
        "starved it while it ran (a canary process's 10 ms sleeps late by > 20 ms at p99 or > 250 ms once): "
        "then its failure is reported as xfail with the canary's figures")
    config.addinivalue_line(
        "markers",
        "realtime_shared: a `realtime` test whose asserts hold beside another such test (states, replies, files, "
        "counts: no rate, latency, jitter or pitch-time figure); make test runs these on two workers beside the "
        "SocketCAN guest, and the other real-time tests alone")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _runs_in_real_time(item):
            item.add_marker(pytest.mark.realtime)
            if item.path.name in _SHARED_MODULES:
                item.add_marker(pytest.mark.realtime_shared)
                if item.path.name in _SHARED_ONE_WORKER:
                    item.add_marker(pytest.mark.xdist_group(item.path.stem))


# The starvation witness of `starvation_excused` tests: a process of its own (the test's own threads cannot delay
# it through this process's interpreter lock) sleeping 10 ms at a time until its stdin closes, printing how late
# its wake-ups were. A robot on a starved host (seen: a load average of 10-15 on two cores, the HIL's processes
# at ~15 % of a core, the mocap's poses 0.2-0.9 s apart) stops or drives badly, which says nothing of the code.
STARVED_P99_MS = 20.0
STARVED_MAX_MS = 250.0
STARVED_ENV = "AMRD_TEST_STARVED_MS"  # "P99,MAX": other thresholds (tests/unit/test_starvation_excused.py)
_CANARY = r"""
import json, select, sys, time
period, t_end, late = float(sys.argv[1]), time.monotonic() + float(sys.argv[2]), []
while time.monotonic() < t_end:
    t0 = time.monotonic()
    if select.select([sys.stdin], [], [], period)[0]:
        break
    late.append(time.monotonic() - t0 - period)
late.sort()
n = len(late)
print(json.dumps({"wakes": n, "p99_ms": 1e3 * late[int(0.99 * (n - 1))] if n else 0.0,
                  "max_ms": 1e3 * late[-1] if n else 0.0}))
"""
_STARVED = pytest.StashKey()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    if item.get_closest_marker("starvation_excused") is None:
        yield
        return
    canary = subprocess.Popen([sys.executable, "-c", _CANARY, "0.01", "900"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        yield
    finally:
        try:
            out, _ = canary.communicate(timeout=30)  # closes its stdin: the canary ends and reports
            item.stash[_STARVED] = json.loads(out)
        except (subprocess.TimeoutExpired, ValueError):
            canary.kill()
            canary.wait()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    seen = item.stash.get(_STARVED, None)
    p99_ms, max_ms = (STARVED_P99_MS, STARVED_MAX_MS) if STARVED_ENV not in os.environ else map(
        float, os.environ[STARVED_ENV].split(","))
    if rep.when == "call" and rep.failed and seen is not None and (seen["p99_ms"] > p99_ms or seen["max_ms"] > max_ms):
        rep.outcome = "skipped"
        rep.wasxfail = (f"host starved while it ran: a 10 ms sleeper woke late by {seen['p99_ms']:.0f} ms at p99, "
                        f"{seen['max_ms']:.0f} ms at most ({seen['wakes']} wake-ups)")
