"""Which path the plant's per-substep arithmetic takes: the compiled kernels (`hil.world.support_kernel`,
`hil.world.actuator_kernel`, `hil.world.geometry_kernel`, numba) by default, or the numpy code they equal bit for
bit. AMRD_KERNEL chooses as it does for the control step (amrd.control.step): `numpy` the numpy code and no numba
import (the vcan guest under software emulation, where compiling takes minutes a process), `numba` a missing numba
an error, `auto` (default) the kernels, or the numpy code with a warning where numba cannot be imported. Loaded at
the first `get()` (the first Plant made), not at import: a process that only reads the plant's types (the mocap's)
imports no numba."""
from __future__ import annotations

import os
import warnings


def load():
    """(support_kernel, actuator_kernel, geometry_kernel) modules, or (None, None, None): the numpy path."""
    choice = os.environ.get("AMRD_KERNEL", "auto")
    if choice not in ("auto", "numba", "numpy"):
        raise ValueError(f"AMRD_KERNEL={choice!r}: expected 'auto', 'numba' or 'numpy'")
    if choice == "numpy":
        return None, None, None
    try:
        from hil.world import actuator_kernel, geometry_kernel, support_kernel
    except ImportError as e:
        if choice == "numba":
            raise ImportError(f"AMRD_KERNEL=numba but the plant's compiled kernels cannot be loaded: {e}") from e
        warnings.warn(f"the HIL plant takes the numpy path (numba unavailable: {e}); same results, slower substeps",
                      RuntimeWarning, stacklevel=2)
        return None, None, None
    return support_kernel, actuator_kernel, geometry_kernel


_loaded: list = []  # the one `load()` of this process


def get():
    """`load()`, once per process."""
    if not _loaded:
        _loaded.append(load())
    return _loaded[0]
