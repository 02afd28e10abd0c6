"""The interpreter's build as the daemon reports it (amrd.runtime.interpreter): a libpython mapped in the process
is a shared build, none a static one; the status document, the robot bench and install-service carry it."""
import os
import shutil
import subprocess
import sys

import pytest

from amrd.cli.install_plan import interpreter_note
from amrd.runtime import interpreter

SHARED_MAPS = """\
55d0c8a00000-55d0c8a01000 r--p 00000000 08:01 1234   /opt/py/bin/python3.11
7f10a0000000-7f10a0200000 r-xp 00000000 08:01 5678   /opt/py/lib/libpython3.11.so.1.0
7f10a0400000-7f10a0421000 rw-p 00000000 00:00 0
7f10a0500000-7f10a0600000 r-xp 00000000 08:01 9999   /lib/x86_64-linux-gnu/libc.so.6
"""
STATIC_MAPS = """\
55d0c8a00000-55d0c8a01000 r-xp 00000000 08:01 1234   /usr/bin/python3.11
7f10a0400000-7f10a0421000 rw-p 00000000 00:00 0          [heap]
7f10a0500000-7f10a0600000 r-xp 00000000 08:01 9999   /lib/x86_64-linux-gnu/libc.so.6
7f10a0700000-7f10a0701000 r--p 00000000 08:01 4321   /srv/data/libpython-notes.txt
garbage line
"""


def test_libpython_found_only_as_a_mapped_shared_library():
    assert interpreter.libpython(SHARED_MAPS) == "/opt/py/lib/libpython3.11.so.1.0"
    assert interpreter.libpython(STATIC_MAPS) is None  # a file named libpython* that is no .so is not it
    assert interpreter.libpython("") is None


def test_report_of_a_shared_and_a_static_build():
    shared = interpreter.report(SHARED_MAPS)
    assert shared["build"] == "shared" and shared["libpython"] == "/opt/py/lib/libpython3.11.so.1.0"
    assert "/opt/py/lib/libpython3.11.so.1.0" in shared["note"] and "docs/service.md" in shared["note"]
    static = interpreter.report(STATIC_MAPS)
    assert static["build"] == "static" and static["libpython"] is None and static["note"] == ""
    assert static["executable"] == os.path.realpath(sys.executable) and static["version"].count(".") == 2


@pytest.mark.skipif(not sys.platform.startswith("linux") or shutil.which("ldd") is None, reason="needs /proc and ldd")
def test_this_process_agrees_with_ldd():
    """The process's own report against an independent reading: the dynamic linker's list of the executable's
    libraries names libpython exactly when the interpreter runs from it."""
    own = interpreter.report()
    out = subprocess.run(["ldd", os.path.realpath(sys.executable)], capture_output=True, text=True, timeout=30).stdout
    linked = any(line.strip().startswith("libpython") for line in out.splitlines())
    assert own["build"] == ("shared" if linked else "static"), (own, out)
    assert interpreter.report() == own and interpreter.report() is not interpreter.report()  # a copy each time


def test_speed_grows_with_the_work():
    small, large = interpreter.speed_us(n=1000, repeats=3), interpreter.speed_us(n=40000, repeats=3)
    assert 0.0 < small < large


def test_install_note_only_for_this_interpreter():
    shared = interpreter.report(SHARED_MAPS)
    assert interpreter_note(sys.executable, shared) == shared["note"] != ""
    assert interpreter_note(sys.executable, interpreter.report(STATIC_MAPS)) == ""
    assert interpreter_note("/nonexistent/python9", shared) == ""  # another interpreter is not inspected
    assert interpreter_note(None, shared) == ""


def test_status_carries_the_interpreter():
    from amrd.testing.lockstep import LockStep, standin_build

    h = LockStep(standin_build())
    try:
        h.step(2)
        st = h.d.status()
    finally:
        h.close()
    assert st["interpreter"] == interpreter.report()
    assert st["interpreter"]["build"] in ("static", "shared", "unknown")


def test_amrctl_status_names_the_interpreter_in_one_row():
    from amrd.ctl.status import status_summary

    static = status_summary({"state": "IDLE", "faults": [], "interpreter": interpreter.report(STATIC_MAPS)})
    assert static[-1].split() == ["python", interpreter.report(STATIC_MAPS)["version"], "static",
                                  f"({os.path.realpath(sys.executable)})"]
    assert static[1] == "  faults  none"  # the row's label widens nothing
    shared = status_summary({"state": "IDLE", "interpreter": interpreter.report(SHARED_MAPS)})
    assert "shared" in shared[-1] and "libpython3.11.so.1.0" in shared[-1] and "docs/service.md" in shared[-1]


def test_summary_for_the_start_line():
    assert interpreter.summary(interpreter.report(STATIC_MAPS)) == (
        f"python {interpreter.report(STATIC_MAPS)['version']} static ({os.path.realpath(sys.executable)})")
    shared = interpreter.summary(interpreter.report(SHARED_MAPS))
    assert " shared (" in shared and shared.endswith("(docs/service.md)")
