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
