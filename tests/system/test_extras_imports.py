"""Optional dependencies seen from a fresh interpreter (what a process has imported): the daemon imports none
of them, the runtime neither zenoh nor python-can, and a missing matplotlib is one line naming its extra
(the message itself: tests/unit/amrd/test_extras.py)."""
import subprocess
import sys

import pytest

pytestmark = pytest.mark.no_deadline  # fresh interpreters import and exit


def test_daemon_imports_no_optional_dependency():
    code = ("import sys; import amrd.cli.run, amrd.runtime.daemon, amrd.io.links, amrd.io.can.link, amrd.io.zenoh.link; "
            "bad = [m for m in ('pymunk', 'matplotlib', 'rich', 'foxglove') if m in sys.modules]; print(bad)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_plot_without_matplotlib_is_one_line(tmp_path):
    # matplotlib hidden by a meta path hook: `amrd sim --plot` says which extra to install
    code = ("import sys, importlib.abc\n"
            "class Block(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path, target=None):\n"
            "        if name.split('.')[0] == 'matplotlib': raise ImportError(name=name)\n"
            "sys.meta_path.insert(0, Block())\n"
            "from amrd.cli.main import main\n"
            f"sys.exit(main(['sim', '--duration', '0.05', '--plot', r'{tmp_path}']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "pip install 'amrd[plots]'" in r.stderr and "Traceback" not in r.stderr


def test_runtime_imports_neither_io_nor_zenoh_nor_python_can():
    """Imports one-directional: model <- control <- runtime <- io / cli; the composition root
    (amrd.io.links.make_daemon) builds the links and hands them to the daemon."""
    code = ("import sys; import amrd.runtime.daemon, amrd.runtime.machine, amrd.runtime.intake, amrd.control.supervisor; "
            "print(sorted(m for m in sys.modules if m.startswith('amrd.io') or m.split('.')[0] in ('zenoh', 'can')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
