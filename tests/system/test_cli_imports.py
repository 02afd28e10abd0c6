"""The command-line tools start without the compiled control kernel: amrctl never calls it, and each of its
runs (a script's loop, a test's round trip) would otherwise pay ~1 s of CPU to import numba."""
import subprocess
import sys

import pytest


@pytest.mark.parametrize("module", ["amrd.ctl.main", "amrd.cli.main", "amrd.payloads", "amrd.control.trajectory"])
def test_tool_imports_leave_numba_out(module):
    code = f"import sys, {module}; print(sorted(m for m in ('numba', 'llvmlite', 'amrd.control.kernel') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"importing {module} loads {out.stdout.strip()}"


def test_control_package_names_still_resolve():
    import amrd.control as c

    assert c.control_step.__module__ == "amrd.control.step"
    assert c.paper_trajectory.__module__ == "amrd.control.trajectory"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        c.nope  # noqa: B018
