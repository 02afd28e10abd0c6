import functools
import inspect
import logging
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
