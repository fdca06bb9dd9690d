"""The one project-wide set of JIT flags.

fastmath allows contraction and reassociation but not 'nnan'/'ninf', so the
stability watch can still see NaN and inf. Results do not depend on the
thread count: every parallel loop writes only its own particle, and the only
parallel reductions are max and integer sums, which are exact.
"""

from numba import njit

FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}
FLAGS = dict(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy", boundscheck=False)

jit = njit(**FLAGS)  # scalar helpers and serial loops
pjit = njit(parallel=True, **FLAGS)  # loops over particles (prange)
