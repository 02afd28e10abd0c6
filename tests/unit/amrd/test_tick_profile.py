"""scripts/tick_profile.py's table (the probe behind docs/performance.md §"The tick's tail"): per function, the
median CPU over the plain ticks and over each kind's, the start-up's tenth left out, a kind no tick had left out."""
from amrd.testing.inprocess import script_module


def _module():
    return script_module("tick_profile")


def test_table_groups_ticks_by_kind():
    m = _module()
    labels = ["Selector.submit", "step.control_step"]
    rows = [([9e9] * 4, [9e9, 9e9], ("selection_submitted",))] * 10 + \
           [([100.0, 100.0, 50.0, 5.0], [0.0, 50.0], ())] * 80 + \
           [([100.0, 300.0, 50.0, 5.0], [60.0, 50.0], ("selection_submitted",))] * 10  # the first 10: start-up
    out = m.table(rows, labels, ["selection_submitted", "lift_sequence"])
    head, ticks = out[0].split(), out[1].split()
    assert head[-2:] == ["plain", "selection_subm"] and "lift_sequence" not in out[0]
    assert ticks[-2:] == ["80", "10"]
    sub = next(line for line in out if line.startswith("Selector.submit")).split()
    assert sub[-2:] == ["0.0", "60.0"]
    sup = next(line for line in out if line.startswith("phase supervise")).split()
    assert sup[-2:] == ["100.0", "300.0"]
