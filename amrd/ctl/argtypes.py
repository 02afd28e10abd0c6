"""The argument types of amrctl's command line: each turns one word into a value or refuses it with one
line naming what to give instead (argparse prints it as a usage error, exit 2)."""
from __future__ import annotations

import argparse
import math


def finite(s: str) -> float:
    try:
        x = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {s!r}")
    return x


def positive(s: str) -> float:
    x = finite(s)
    if x <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}")
    return x


def nonnegative(s: str) -> float:
    x = finite(s)
    if x < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {s!r}")
    return x


def count(s: str) -> int:
    """A whole number >= 1 (samples, a window)."""
    try:
        n = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {s!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {s!r}")
    return n


def port(s: str) -> int:
    try:
        x = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {s!r}") from None
    if not 0 <= x <= 65535:
        raise argparse.ArgumentTypeError(f"port {x} is not in 0..65535")
    return x


def robot(s: str) -> str:
    if not s or any(c in s for c in "/*$#?") or s.strip() != s:
        raise argparse.ArgumentTypeError(f"robot name {s!r} must be one key chunk (no '/', '*', '$', '#', '?')")
    return s


def joint(s: str) -> int:
    """A joint number, 1-based."""
    try:
        k = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a joint number 1..n, got {s!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"expected a joint number 1..n (1-based), got {s!r}")
    return k


__all__ = ["finite", "positive", "nonnegative", "count", "port", "robot", "joint"]
