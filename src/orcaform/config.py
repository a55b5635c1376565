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

#: Flags for kernels on the hot path of one ORCA step (the serial driver's body, grid build,
#: neighbour query, LP1/LP2): inlined into their callers at numba's IR level.  A call between
#: compiled functions that passes arrays costs tens of nanoseconds (argument structs,
#: reference counts), which for a handful of agents is most of a step: inlining these took a
#: 4-agent ORCA step from 2.7 to 1.7 us (CPU time) for 12 % more compile time.  Same
#: arithmetic either way (the reference tests are bit-exact).
INLINE_FLAGS: dict = {**KERNEL_FLAGS, "inline": "always"}

#: Flags for the ``prange`` drivers (parallel over agents).
PARALLEL_FLAGS: dict = {**KERNEL_FLAGS, "parallel": True}

#: RVO2's epsilon: lines count as parallel when ``|det| <= RVO_EPSILON``.
RVO_EPSILON: float = 1e-5
