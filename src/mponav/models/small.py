"""Small-matrix helpers on scalars, for the per-sample kernels.

numba turns ``C @ v`` on small float arrays into a BLAS call, which for a 3×3 matrix costs
more than its nine multiplications, and every temporary array is a heap allocation whose
reference count is kept with atomic operations.  These helpers take the vector as three
floats and return a tuple of floats: nothing is allocated and nothing reference-counted,
and a slot of a flat state vector is read or written in place::

    s[i], s[i + 1], s[i + 2] = mat3_vec(C, s[i], s[i + 1], s[i + 2])

Sums run in index order, as a textbook loop would.  The helpers are inlined into their
callers (``inline="always"``): a call that numba cannot see through keeps the caller's
arrays reference-counted around it.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["cross3", "mat3_vec", "mat3t_vec", "norm3"]


@njit(cache=True, inline="always")
def mat3_vec(C, x, y, z):
    """``C (x, y, z)`` for a 3×3 ``C``, as a tuple."""
    return (C[0, 0] * x + C[0, 1] * y + C[0, 2] * z,
            C[1, 0] * x + C[1, 1] * y + C[1, 2] * z,
            C[2, 0] * x + C[2, 1] * y + C[2, 2] * z)


@njit(cache=True, inline="always")
def mat3t_vec(C, x, y, z):
    """``Cᵀ (x, y, z)`` for a 3×3 ``C``, as a tuple."""
    return (C[0, 0] * x + C[1, 0] * y + C[2, 0] * z,
            C[0, 1] * x + C[1, 1] * y + C[2, 1] * z,
            C[0, 2] * x + C[1, 2] * y + C[2, 2] * z)


@njit(cache=True, inline="always")
def cross3(ax, ay, az, bx, by, bz):
    """``a × b``, as a tuple."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True, inline="always")
def norm3(x, y, z):
    """``|(x, y, z)|``."""
    return math.sqrt(x * x + y * y + z * z)
