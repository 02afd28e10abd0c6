"""The `starvation_excused` marker (tests/conftest.py): a marked real-time test that fails on a quiet host is a
failure; the same failure while the canary saw the host starved is an xfail that names the canary's figures; a
pass is a pass either way."""
import pathlib

pytest_plugins = ["pytester"]

CONFTEST = (pathlib.Path(__file__).parents[1] / "conftest.py").read_text()
TESTS = """
import pytest

@pytest.mark.starvation_excused
def test_fails():
    assert False, "the robot stopped"

@pytest.mark.starvation_excused
def test_passes():
    pass

def test_unmarked_fails():
    assert False
"""


def _run(pytester, monkeypatch, thresholds):
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(test_marked=TESTS)
    if thresholds is not None:
        monkeypatch.setenv("AMRD_TEST_STARVED_MS", thresholds)
    else:
        monkeypatch.delenv("AMRD_TEST_STARVED_MS", raising=False)
    return pytester.runpytest_inprocess("-p", "no:cacheprovider", "-rxX")


def test_a_failure_on_a_quiet_host_is_a_failure(pytester, monkeypatch):
    r = _run(pytester, monkeypatch, "1e9,1e9")  # nothing counts as starved
    r.assert_outcomes(failed=2, passed=1)


def test_a_failure_on_a_starved_host_is_an_xfail_naming_the_canary(pytester, monkeypatch):
    r = _run(pytester, monkeypatch, "-1,-1")  # every canary counts as starved
    r.assert_outcomes(failed=1, passed=1, xfailed=1)  # the unmarked test still fails
    assert any("host starved while it ran" in ln and "wake-ups" in ln for ln in r.outlines), r.outlines
