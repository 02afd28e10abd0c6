"""What only a fresh process shows: the kernel chosen by $AMRD_KERNEL at import, and `python -m
amrd.cli.main check-config` exiting 2 on a bad build (in process: tests/unit/amrd/test_kernel.py,
test_config.py)."""
import os
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_kernel_choice_by_environment(tmp_path):
    """AMRD_KERNEL=numpy takes the numpy path; an unknown value is an error that names it."""
    code = "from amrd.control import step; print(step.KERNEL)"
    env = dict(os.environ, AMRD_KERNEL="numpy")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "numpy", out.stderr
    env["AMRD_KERNEL"] = "fast"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "AMRD_KERNEL='fast'" in out.stderr


def test_check_config_console_script_exit_code(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nfoo: 1\n")
    r = subprocess.run([sys.executable, "-m", "amrd.cli.main", "check-config", str(bad)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert "foo" in r.stderr and "geometry" in r.stderr
