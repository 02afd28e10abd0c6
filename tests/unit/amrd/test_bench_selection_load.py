"""The loop part's selection load (amrd.bench.support.SelectionLoad) runs: its script is a program of its own
(python -c), so nothing else imports it or would see it fail."""
import os
import time

import pytest

from amrd.bench.support import SelectionLoad


@pytest.mark.slow  # a fresh interpreter imports the selection (and its compiled kernel): 5-15 s
def test_selection_load_runs_its_blocks_and_selects():
    cpu = sorted(os.sched_getaffinity(0))[-1]
    load = SelectionLoad(cpu, 10, time.monotonic(), 0.6, block_s=0.3, seed=1)
    r = load.result()
    assert r["blocks"] and {on for _, _, on in r["blocks"]} == {True, False}
    assert r["selections"] > 0
