"""A console script's main(argv) run in this process as a test runs it in a subprocess: its exit code and
what it wrote to stdout and stderr, as a subprocess.CompletedProcess, without a fresh interpreter's start-up
(imports, the compiled kernel's cache load). An argparse usage error (SystemExit) is its exit code.
`run_amrctl`: amrctl's main with its out / err streams passed in (the way amrctl's tests drive it).
`run_daemon_ticks`: a made daemon's loop on a thread of its own for a few ticks on the real clock.
`script_module`: a probe of the checkout's scripts/ directory imported as a module (the tests of its pure parts)."""
from __future__ import annotations

import contextlib
import importlib.util
import io
import pathlib
import subprocess
import threading

from amrd.ctl.main import main as amrctl_main


def run_amrctl(argv, console=None) -> tuple[int, str, str]:
    """amrctl's main(argv) with its output streams given to it: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    rc = amrctl_main(argv, out=out, err=err, console=console)
    return rc, out.getvalue(), err.getvalue()


def script_module(name: str):
    """scripts/NAME.py of the checkout this package is in, imported as a module named NAME (its main not run);
    FileNotFoundError naming the path where there is none (an installed wheel has no scripts)."""
    path = pathlib.Path(__file__).resolve().parents[2] / "scripts" / f"{name}.py"
    if not path.is_file():
        raise FileNotFoundError(f"no script {path}: the probes are in a checkout, not in the installed package")
    spec = importlib.util.spec_from_file_location(name, path)
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def run_main(main, argv) -> subprocess.CompletedProcess:
    out, err = io.StringIO(), io.StringIO()
    argv = [str(a) for a in argv]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    return subprocess.CompletedProcess(argv, int(rc or 0), out.getvalue(), err.getvalue())


def run_daemon_ticks(d, bus, max_ticks: int, timeout_s: float = 10.0) -> bool:
    """Open daemon `d`, run `max_ticks` of its loop on a thread named test-loop (the real-time knobs it applies
    stay on that thread), close it and shut `bus` down; True when the loop ended within `timeout_s`."""
    loop = threading.Thread(target=d.run, kwargs={"max_ticks": max_ticks}, name="test-loop")
    try:
        d.open()
        loop.start()
        loop.join(timeout_s)
    finally:
        d.close()
        bus.shutdown()
    return not loop.is_alive()


__all__ = ["run_amrctl", "run_daemon_ticks", "run_main", "script_module"]
