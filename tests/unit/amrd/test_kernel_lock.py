"""The kernel's cache lock: exclusive while held, free after, and found where numba keeps its cache."""
import fcntl
import os

import pytest

from amrd.control.kernel_lock import LOCK_NAME, CacheLock, lock_dirs


def _try_lock(path):
    fd = os.open(path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    except BlockingIOError:
        return False
    finally:
        os.close(fd)


def test_lock_is_exclusive_while_held_and_free_after(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    lock = CacheLock(__file__).acquire()
    assert lock.path == str(tmp_path / LOCK_NAME)
    assert not _try_lock(lock.path)  # another open file description cannot take it
    lock.release()
    assert _try_lock(str(tmp_path / LOCK_NAME))


def test_lock_dirs_in_numbas_order(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    d = lock_dirs("/opt/x/amrd/control/kernel.py")
    assert d[0] == str(tmp_path) and d[1] == "/opt/x/amrd/control/__pycache__"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    assert lock_dirs("/opt/x/kernel.py")[0] == "/opt/x/__pycache__"


def test_an_unusable_directory_falls_to_the_next(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")  # a file where a directory should be: makedirs fails
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker / "sub"))
    lock = CacheLock(str(tmp_path / "pkg" / "kernel.py"))
    assert lock.path == str(tmp_path / "pkg" / "__pycache__" / LOCK_NAME)
    lock.acquire().release()
    lock.release()  # twice is harmless
