"""Files that a later run reads, written so that a kill at any instant leaves the old or the new file.

write_atomic(path, data): the bytes go to a temporary file in the same directory, are flushed to disk
(fsync), get their mode (and group) and are renamed over `path`; the directory is fsync'ed so that the
rename itself survives a power loss. A reader sees the old content or the new one, never a torn file.
A kill between the create and the rename can leave a `.NAME.*.tmp` beside it, never a torn NAME.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def fsync_dir(directory: Path) -> None:
    """Make a rename or a create in `directory` durable (best effort where the file system refuses)."""
    try:
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: str | os.PathLike, data: bytes | str, mode: int = 0o644, gid: int | None = None,
                 uid: int | None = None, replace: bool = True) -> Path:
    """Replace `path` by `data` atomically (same directory temp file, fsync, chmod/chown, rename, dir fsync);
    with `gid` and/or `uid` the file is chowned to them (owner root when only the group is given).
    replace=False: create `path`, which must not exist (FileExistsError, nothing written): the complete
    temporary file is hard-linked to the name, so the name never shows a partial file either."""
    path = Path(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        if gid is not None or uid is not None:
            os.chown(tmp, 0 if uid is None else uid, -1 if gid is None else gid)
        if replace:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
            os.unlink(tmp)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fsync_dir(path.parent)
    return path
