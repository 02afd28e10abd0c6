"""`amrd bench --quick --json --skip-loop` as a process: every part of the report is there and the control
step is the compiled one (the parts themselves: tests/unit/amrd/test_perf_core.py, test_bench_*.py)."""
import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_bench_smoke():
    r = subprocess.run([sys.executable, "-m", "amrd.cli.main", "bench", "--quick", "--json", "--skip-loop"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    for k in ("tick_us", "select_ms", "beam", "loop", "pose_to_can_us", "checks"):
        assert k in doc
    assert {"n4", "n8", "n12", "n16", "ratio_n16_n8", "n8_numpy", "ratio_numpy_kernel_n8"} <= set(doc["tick_us"])
    assert doc["tick_us"]["kernel"] == "numba"
    kc = doc["kernel_cost"]
    assert kc["numba"]["import_s"] > 0 and kc["numpy"]["rss_mb"] > 0
    assert {"reduced", "full", "agreement"} <= set(doc["select_ms"])
