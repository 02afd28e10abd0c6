"""The selection worker in a process of its own (the daemon's default): the same selection as inline, and in
lock-step the same decisions, submitted at t_k - lead (inline and thread: tests/unit/amrd/test_runtime_selector.py,
whose helpers this uses; the worker's faults: test_selector_worker_faults.py)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit" / "amrd"))

from amrd.model.modes import mode_table  # noqa: E402
from amrd.runtime.selector import Selector  # noqa: E402
from amrd.testing.lockstep import standin_build as make_build  # noqa: E402
from test_runtime_selector import check_lockstep_against_inline, selections  # noqa: E402


def test_the_process_worker_gives_the_same_selection_as_inline():
    results = selections(make_build(), ("inline", "process"))
    assert results["inline"] == results["process"]


def test_lockstep_with_the_process_worker_is_deterministic_and_submitted_before_tk():
    check_lockstep_against_inline("process")


def test_close_sends_the_empty_record_and_the_worker_returns():
    b = make_build()
    s = Selector(b, mode_table(b), b.controller, "process")
    s.start()
    proc = s._proc
    assert proc is not None and proc.poll() is None
    s.close()
    assert proc.returncode == 0  # it returned on the empty record (a kill would be -9)
