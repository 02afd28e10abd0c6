"""Console scripts on a closed pipe: `amrctl status | head -1` ends quietly, as `cat` does.

When the reader of stdout goes away, the next write raises BrokenPipeError. The console scripts
(amrd, amrctl, amr-hil) then stop writing, point stdout at /dev/null so that the interpreter's final
flush cannot fail again, and exit 141 (128 + SIGPIPE: what a shell reports for a command killed by a
closed pipe) without a message. The daemon's own sockets are untouched: SIGPIPE stays ignored, as
Python sets it.
"""
from __future__ import annotations

import functools
import os
import sys

EXIT_PIPE = 141  # 128 + SIGPIPE


def _silence_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # stdout without a file descriptor (a test's StringIO)
        pass


def quiet_pipe(main):
    """Wrap a console script's `main(argv=None, ...) -> int`: a closed stdout exits 141 without a word."""

    @functools.wraps(main)
    def wrapper(*args, **kwargs):
        try:
            try:
                return main(*args, **kwargs)
            finally:  # inside the guard (also for argparse's --help exit): a pipe closed after the last write
                sys.stdout.flush()
        except BrokenPipeError:
            _silence_stdout()
            return EXIT_PIPE

    return wrapper
