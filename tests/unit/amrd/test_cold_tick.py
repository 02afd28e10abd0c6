"""scripts/cold_tick.py's probes (docs/performance.md §"What else was tried against the cold tick"): the warm-up
pass runs the supervisor on the inputs the daemon last built and drops the result; its variant sleeps, runs the
pass and spins to the same gap; --huge collapses anonymous memory into 2 MB pages."""
import pathlib
import time
import types

import numpy as np
import pytest

from amrd.testing.inprocess import script_module


def _module():
    return script_module("cold_tick")


def test_warm_pass_replays_the_last_inputs_and_keeps_the_state(monkeypatch):
    from amrd.control import supervisor as sv
    seen = []
    monkeypatch.setattr(sv, "tick_inputs", lambda *a: ("inputs", a))
    monkeypatch.setattr(sv, "supervise", lambda ctx, st, inp: seen.append((ctx, st, inp)) or ("cmd", "next", ()))
    m = _module()
    d = types.SimpleNamespace(sup_ctx="ctx", sup="state")
    warm = m.WarmPass(d)
    warm()  # nothing built yet: no pass
    assert seen == [] and warm.cpu_us == []
    made = sv.tick_inputs(1, 2)  # what the daemon's tick calls
    warm()
    assert seen == [("ctx", "state", made)] and made == ("inputs", (1, 2))
    assert d.sup == "state" and len(warm.cpu_us) == 1 and warm.cpu_us[0] >= 0.0


def test_sleep_warm_variant_fills_the_same_gap():
    m = _module()
    calls = []
    v = m.gap_variants(100.0, warm=lambda: calls.append(time.perf_counter()))
    name = next(k for k in v if k.startswith("sleep+warm"))
    t0 = time.perf_counter()
    v[name]()
    t1 = time.perf_counter()
    assert len(calls) == 1
    assert t1 - t0 >= 0.9 * 0.01 - 1e-4  # the whole gap, as the plain sleep's
    assert t1 - calls[0] >= m.WARM_LEAD_S - 2e-4  # the pass ran about WARM_LEAD_S before the gap's end
    assert not any(k.startswith("sleep+warm") for k in m.gap_variants(100.0))


def test_collapse_reports_huge_pages_of_this_process():
    m = _module()
    if not pathlib.Path("/sys/kernel/mm/transparent_hugepage/enabled").exists():
        pytest.skip("no transparent huge pages on this kernel")
    keep = np.ones(8 << 20, dtype=np.uint8)  # 8 MB of private anonymous memory
    kb = m.collapse_huge()
    assert isinstance(kb, int) and kb >= 0
    assert int(keep.sum()) == 8 << 20  # the memory reads the same after the collapse
