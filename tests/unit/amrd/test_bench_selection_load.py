"""The loop part's selection load (amrd.bench.support.SelectionLoad) runs: its script is a program of its own
(python -c), so nothing else imports it or would see it fail."""
import os
import time

import pytest

from amrd.bench.support import SelectionLoad


@pytest.mark.slow  # a fresh interpreter imports the selection (and its compiled kernel): ~1 s
def test_selection_load_script_runs_and_reports_its_blocks():
    cpu = sorted(os.sched_getaffinity(0))[-1]
    # at the test's own priority: at nice 10 more, beside two busy test workers, it would wait ~12 s for the CPU
    load = SelectionLoad(cpu, 0, time.monotonic(), 0.6, block_s=0.3, seed=1)
    r = load.result()  # raises when the script fails (a missing import, say), naming its last line
    assert r["blocks"] and all(a <= b for a, b, _ in r["blocks"])
    assert isinstance(r["selections"], int) and r["selections"] >= 0  # it warmed up with one selection first
