"""Processes that import the control kernel at once on a cold numba cache (a fresh install: the daemon and its
selection worker, the HIL's processes, a test run's workers) all get a working kernel, and so does a process
that loads the cache they wrote. Without the cache lock (amrd/control/kernel_lock.py) numba's gufunc cache can
be left with mismatched files, and every call of the gufunc then crashes the process.

The gufunc's two cache files (the kernel and its wrapper) are what a race can leave mismatched, so they are
what starts cold here: the kernel's other functions are copied from this process's cache into the fresh one,
so the racing processes compile the gufunc (~3 s of CPU) rather than the whole kernel (~25 s). Where this
process has no kernel cache to copy, the whole kernel starts cold."""
import hashlib
import os
import shutil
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


def gufunc_files(names) -> list[str]:
    """The cache files of the kernel's gufunc `step` (kernel.step-LINE..., guf-kernel.step-LINE...)."""
    return sorted(f for f in names if f.split(".")[0] in ("kernel", "guf-kernel") and ".step-" in f)


def seed_cache(cache_dir) -> str | None:
    """This process's kernel cache, but for the gufunc's files, copied where numba looks for the kernel's
    cache under NUMBA_CACHE_DIR=cache_dir (the kernel's directory name, '_', the SHA-1 of its path); the
    directory written, or None when this process has no kernel cache."""
    from amrd.control import kernel

    warm = kernel.step_one.stats.cache_path if kernel.CACHE else None
    if not warm or not os.path.isdir(warm):
        return None
    src_dir = os.path.dirname(os.path.abspath(kernel.__file__))
    target = os.path.join(cache_dir, f"{os.path.basename(src_dir)}_{hashlib.sha1(src_dir.encode()).hexdigest()}")
    os.makedirs(target)
    gufunc = set(gufunc_files(os.listdir(warm)))
    for f in os.listdir(warm):
        if f.split(".")[0] == "kernel" and f.endswith((".nbi", ".nbc")) and f not in gufunc:
            shutil.copy2(os.path.join(warm, f), target)
    return target


def test_cold_cache_imported_by_three_processes_at_once_then_loaded(tmp_path):
    cache = tmp_path / "numba"
    seeded = seed_cache(cache)
    if seeded is not None:
        assert os.listdir(seeded) and gufunc_files(os.listdir(seeded)) == []  # the gufunc's part cold
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    procs = [subprocess.Popen([sys.executable, "-c", CALL], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0 and out.strip() == "ok", (p.returncode, err[-600:])
    if seeded is not None:  # the racing processes wrote the gufunc's two files beside the copied ones
        names = gufunc_files(os.listdir(seeded))
        assert any(f.startswith("kernel.") for f in names) and any(f.startswith("guf-kernel.") for f in names), names
    again = subprocess.run([sys.executable, "-c", CALL], env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and again.stdout.strip() == "ok", (again.returncode, again.stderr[-600:])
    assert (cache / "amrd-kernel-cache.lock").exists()
