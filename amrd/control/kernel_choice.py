"""AMRD_KERNEL: which path the compiled arithmetic takes, for the control step (amrd.control.step) and the HIL
plant (hil.world.kernels) alike. `numpy` the numpy reference code and no numba import, `numba` the compiled
kernels or an error, `auto` (default) the kernels, or the numpy code with a warning where numba cannot be
imported. Importing this module imports nothing compiled."""
from __future__ import annotations

import importlib
import os
import warnings

CHOICES = ("auto", "numba", "numpy")


def load_kernels(modules: tuple[str, ...], what: str, slower: str) -> tuple | None:
    """The modules named `modules` imported, or None for the numpy path (AMRD_KERNEL=numpy, or numba missing
    under `auto`: a RuntimeWarning saying `what` takes the numpy path, `slower` slower). A bad AMRD_KERNEL is a
    ValueError naming it."""
    choice = os.environ.get("AMRD_KERNEL", "auto")
    if choice not in CHOICES:
        raise ValueError(f"AMRD_KERNEL={choice!r}: expected 'auto', 'numba' or 'numpy'")
    if choice == "numpy":
        return None
    try:
        return tuple(importlib.import_module(m) for m in modules)
    except ImportError as e:
        if choice == "numba":
            raise ImportError(f"AMRD_KERNEL=numba but {what}'s compiled kernels cannot be loaded: {e}") from e
        warnings.warn(f"{what} takes the numpy path (numba unavailable: {e}); same results, {slower}",
                      RuntimeWarning, stacklevel=3)
        return None
