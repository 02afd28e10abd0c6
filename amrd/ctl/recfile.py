"""The file under a recording (amrctl record, the HIL's --report MCAP): bytes go to the operating system as
they are written (no buffer in this process, so a SIGKILL loses nothing written), `sync()` puts them on
the disk (fsync) at most once per `sync_every_s`, and the first write error (a full disk: ENOSPC, an I/O
error) ends the file: later writes are dropped and counted, `error` says why in one line.

The readers here take what a cut file still holds: whole JSON lines (a torn last line skipped), MCAP
records up to the first incomplete one (the `mcap` library's stream reader, which needs no summary
section: the file of a killed recorder has none).
"""
from __future__ import annotations

import errno
import json
import os
import threading
import time
from dataclasses import dataclass, field

SYNC_EVERY_S = 1.0  # the recordings' promise: a cut file holds everything but at most its last second


def describe_oserror(e: OSError) -> str:
    """'disk full (No space left on device)' and the like: what the operator reads in the one line."""
    why = e.strerror or str(e)
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"disk full ({why})"
    return why


class RecordFile:
    """A binary file written straight to the OS (os.write), synced once a second; thread-safe.
    Offers write / flush / seek / tell, enough for the MCAP writer (which may seek back to patch a length)."""

    def __init__(self, path: str, sync_every_s: float = SYNC_EVERY_S, clock=time.monotonic, on_error=None):
        """on_error(): called once, at the first failed write or sync."""
        self.path = str(path)
        self.on_error = on_error
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.lock = threading.RLock()
        self.sync_every_s, self.clock = sync_every_s, clock
        self.t_sync = clock()
        self.error: str | None = None  # set once, by the first failed write or sync
        self.written = 0
        self.dropped = 0  # writes refused after the error
        self.closed = False

    # --- file-like (what the MCAP writer calls) ---
    def write(self, data) -> int:
        data = memoryview(bytes(data))
        with self.lock:
            if self.error is not None or self.closed:
                self.dropped += 1
                raise OSError(errno.EIO, f"recording ended: {self.error or 'closed'}")
            done = 0
            try:
                while done < len(data):
                    done += os.write(self.fd, data[done:])
            except OSError as e:
                self._fail(e)
                self.written += done
                raise
            self.written += done
            return done

    def seek(self, offset: int, whence: int = 0) -> int:
        with self.lock:
            return os.lseek(self.fd, offset, whence)

    def tell(self) -> int:
        return self.seek(0, os.SEEK_CUR)

    def flush(self) -> None:
        """Nothing is buffered here; the MCAP writer calls it after a chunk."""

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    # --- the recorder's side ---
    def sync(self, force: bool = False) -> None:
        """fsync when `sync_every_s` has passed since the last one (or `force`); an error ends the file."""
        with self.lock:
            if self.closed or self.error is not None:
                return
            now = self.clock()
            if not force and now - self.t_sync < self.sync_every_s:
                return
            self.t_sync = now
            try:
                os.fsync(self.fd)
            except OSError as e:
                if e.errno not in (errno.EINVAL, errno.EROFS):  # a file system without fsync is not an error
                    self._fail(e)

    def _fail(self, e: OSError) -> None:
        self.error = describe_oserror(e)
        if self.on_error is not None:
            try:
                self.on_error()
            except Exception:
                pass

    def truncate(self, size: int) -> None:
        """Cut the file back to `size` bytes (a torn last line after a failed write)."""
        with self.lock:
            try:
                os.ftruncate(self.fd, size)
                os.lseek(self.fd, size, os.SEEK_SET)
            except OSError:
                pass

    def close(self) -> None:
        with self.lock:
            if self.closed:
                return
            self.sync(force=True)
            self.closed = True
            try:
                os.close(self.fd)
            except OSError:
                pass


def read_jsonl(text: str) -> tuple[list[dict], int]:
    """(the objects of the whole lines, how many lines did not parse: a torn last line counts 1)."""
    out, bad = [], 0
    for line in text.splitlines():
        if not line.strip():
            continue
        try:
            doc = json.loads(line)
        except json.JSONDecodeError:
            bad += 1
            continue
        if isinstance(doc, dict):
            out.append(doc)
    return out, bad


@dataclass
class McapRead:
    """What an MCAP file holds, read front to back: messages [(topic, log_time_ns, data), ...] in file order,
    metadata {name: {key: value}}, attachments {name: data}; `why` is None for a whole file, else why it
    ended early (the first record that is not whole)."""

    messages: list[tuple[str, int, bytes]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    why: str | None = None


def read_mcap(path: str) -> McapRead:
    """The records of an MCAP file, complete or cut (a recorder killed, a power cut): the `mcap` library's
    stream reader, which needs no summary section, stopping at the first record that is not whole.
    OSError when the file cannot be opened; a torn file is never an error (`why` says where it ended)."""
    from mcap.records import Attachment, Channel, Chunk, Message, Metadata
    from mcap.stream_reader import StreamReader, breakup_chunk

    topics: dict[int, str] = {}
    got = McapRead()

    def take(rec) -> None:
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            got.messages.append((topics.get(rec.channel_id, "?"), rec.log_time, rec.data))
        elif isinstance(rec, Metadata):
            got.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            got.attachments[rec.name] = rec.data

    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    for r in breakup_chunk(rec):
                        take(r)
                else:
                    take(rec)
        except Exception as e:  # the mcap library's errors for a cut record (EndOfFile, bad length, ...)
            got.why = f"{type(e).__name__}: {e}"[:200]
    return got
