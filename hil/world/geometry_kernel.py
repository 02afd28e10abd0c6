"""The ground truth's chain geometry compiled (numba): the robot's clearance to its obstacles (`Plant.clearance`)
from the head's pose and the links' attitudes.

It computes what `Plant.clearance` computes over `Plant.segments` (`hil.world.support.chain_poses` /
`joint_chain`), in the same order with the same IEEE operations and the C library's hypot; the attitudes' cosines
and sines are numpy's (the caller's), so the result is equal bit for bit (tests/hil/test_support_kernel.py). The
function carries its signature: compiled (or loaded from numba's cache) when this module is imported.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import types as nt

from amrd.control.kernel_lock import CacheLock
from hil.world.actuator_kernel import npmax, npmin
from hil.world.support_kernel import CACHE

# held from here to the end of this module: the decoration below compiles or loads the cache
_cache_lock = CacheLock(__file__).acquire()

F1 = nt.float64[::1]
F2 = nt.float64[:, ::1]


@numba.njit(nt.float64(nt.float64, nt.float64, nt.float64, nt.float64, F1, F1, nt.float64, F2, F1, nt.float64),
            cache=CACHE, error_model="numpy")
def clearance(x0, y0, hc, hs, c, s, l, obstacles, radii, link_radius):
    """min over the obstacles (k, 2) and the centre lines of the head (p_h to joint_1) and the links (joint_i to
    joint_{i+1}) of the distance from the obstacle's centre to the line, less its radius and the links' radius [m];
    (x0, y0) = p_h, (hc, hs) = e(theta_h), (c, s) (n,) = e(theta_i). inf without obstacles."""
    n = c.shape[0]
    # the axes as chain_poses walks them, then the joints as joint_chain puts them: joint_1 = axis_1 - l e(theta_1),
    # joint_{i+1} = axis_i + l e(theta_i)
    jx = np.empty(n + 1)
    jy = np.empty(n + 1)
    ax = x0 + l * hc
    ay = y0 + l * hs
    for i in range(n):
        dx = l * c[i]
        dy = l * s[i]
        bx = ax + dx
        by = ay + dy
        jx[i + 1] = bx + l * c[i]
        jy[i + 1] = by + l * s[i]
        if i == 0:
            jx[0] = bx - l * c[0]
            jy[0] = by - l * s[0]
        ax = bx + dx
        ay = by + dy
    best = math.inf
    for k in range(obstacles.shape[0]):
        px = obstacles[k, 0]
        py = obstacles[k, 1]
        dmin = math.inf
        for j in range(n + 1):
            a0 = x0 if j == 0 else jx[j - 1]
            a1 = y0 if j == 0 else jy[j - 1]
            e0 = jx[j] - a0
            e1 = jy[j] - a1
            t = ((px - a0) * e0 + (py - a1) * e1) / npmax(e0 * e0 + e1 * e1, 1e-12)
            t = npmin(npmax(t, 0.0), 1.0)
            d = np.hypot(a0 + t * e0 - px, a1 + t * e1 - py)
            if j == 0 or d < dmin:
                dmin = d
        d = dmin - radii[k] - link_radius
        if d < best:
            best = d
    return best


_cache_lock.release()  # the compiled function of this module is decorated: the cache is whole
