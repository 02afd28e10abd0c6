"""Which path the plant's per-substep arithmetic takes: the compiled kernels (`hil.world.support_kernel`,
`hil.world.actuator_kernel`, `hil.world.geometry_kernel`, numba) by default, or the numpy code they equal bit for
bit. AMRD_KERNEL chooses as it does for the control step (amrd.control.step): `numpy` the numpy code and no numba
import (the vcan guest under software emulation, where compiling takes minutes a process), `numba` a missing numba
an error, `auto` (default) the kernels, or the numpy code with a warning where numba cannot be imported. Loaded at
the first `get()` (the first Plant made), not at import: a process that only reads the plant's types (the mocap's)
imports no numba."""
from __future__ import annotations

from amrd.control.kernel_choice import load_kernels


def load():
    """(support_kernel, actuator_kernel, geometry_kernel) modules, or (None, None, None): the numpy path."""
    loaded = load_kernels(("hil.world.support_kernel", "hil.world.actuator_kernel", "hil.world.geometry_kernel"),
                          "the HIL plant", "slower substeps")
    return (None, None, None) if loaded is None else loaded


_loaded: list = []  # the one `load()` of this process


def get():
    """`load()`, once per process."""
    if not _loaded:
        _loaded.append(load())
    return _loaded[0]


def bodies():
    """(hil.world.body_kernel, its table of chipmunk's C functions) where the kernels are loaded and its compiled calls
    read and write what cffi's do (`body_kernel.table`); None: the plant calls chipmunk through cffi."""
    if get()[0] is None:
        return None
    from hil.world import chipmunk

    if chipmunk.lib is None:
        return None
    from hil.world import body_kernel

    fn = body_kernel.table()
    return None if fn is None else (body_kernel, fn)
