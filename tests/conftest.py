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
