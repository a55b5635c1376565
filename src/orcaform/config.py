"""One place for numba flags and library-wide numeric defaults.

Every ``@njit`` in orcaform takes its flags from here so that caching, the error model and
the (absent) fast-math setting are the same everywhere.  ``fastmath`` stays off on purpose:
it lets LLVM reorder floating-point arithmetic, which breaks agreement with RVO2 and
bit-for-bit determinism.
"""

from __future__ import annotations

#: Flags for serial kernels.  ``error_model="numpy"`` makes a division by zero give inf/nan as
#: in C++ instead of raising, and skips the per-division check.
KERNEL_FLAGS: dict = {
    "cache": True,
    "nogil": True,
    "fastmath": False,
    "error_model": "numpy",
    "boundscheck": False,
}

#: Flags for the ``prange`` drivers (parallel over agents).
PARALLEL_FLAGS: dict = {**KERNEL_FLAGS, "parallel": True}

#: RVO2's epsilon: lines count as parallel when ``|det| <= RVO_EPSILON``.
RVO_EPSILON: float = 1e-5
