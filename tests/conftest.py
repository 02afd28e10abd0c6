import logging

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
# e.g. a compiler or cantools' command line, keeps no deadline). `make test-host` runs the others on two
# workers, then these alone, so that no test's timing competes with another test for the CPU.
_REALTIME_WORDS = ("realtime", "--serve", "serve_robot", "served", "nodes=\"process\"", "\"--nodes\", \"process\"",
                   "Fleet", "fleet", "soak", "cyclictest", "run_amrd", "amrd_proc")


def _runs_in_real_time(item) -> bool:
    if "system" in item.path.parts:
        return True
    fn = getattr(item, "function", None)
    try:
        import inspect

        src = inspect.getsource(fn) if fn is not None else ""
    except (OSError, TypeError):
        src = ""
    return any(w in src for w in _REALTIME_WORDS)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _runs_in_real_time(item):
            item.add_marker(pytest.mark.realtime)
