"""Processes that import the control kernel at once on a cold numba cache (a fresh install: the daemon and its
selection worker, the HIL's processes, a test run's workers) all get a working kernel, and so does a process
that loads the cache they wrote. Without the cache lock (amrd/control/kernel_lock.py) numba's gufunc cache can
be left with mismatched files, and every call of the gufunc then crashes the process."""
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.no_deadline  # processes compile and exit

CALL = """
import numpy as np
from amrd import control, model
from amrd.build.config import load_build
b = load_build("paper-n8")
tab = model.mode_table(b, "full")
wd, wdd = control.paper_trajectory()(5.3)
phi = np.linspace(-0.2, 0.2, b.n)
r = control.control_step(b, "smooth", 5.3, 5.0, np.zeros(3), phi, tab.rows, wd, wdd, np.ones((1, 2)), margin=True)
r1 = control.control_step(b, "smooth", 5.3, 5.0, np.zeros(3), phi, tab.rows[0], wd, wdd, np.ones((1, 2)))
assert np.isfinite(r.s).all() and np.isfinite(r1.s), (r.s, r1.s)
print("ok")
"""


def test_cold_cache_imported_by_three_processes_at_once_then_loaded(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    procs = [subprocess.Popen([sys.executable, "-c", CALL], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0 and out.strip() == "ok", (p.returncode, err[-600:])
    again = subprocess.run([sys.executable, "-c", CALL], env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and again.stdout.strip() == "ok", (again.returncode, again.stderr[-600:])
    assert (tmp_path / "numba" / "amrd-kernel-cache.lock").exists()
