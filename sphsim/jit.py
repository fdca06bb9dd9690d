"""The one project-wide set of JIT flags.

fastmath allows contraction but not 'nnan'/'ninf', so the stability watch can
still see NaN and inf, and not 'reassoc': with reassociation a kernel freshly
compiled and the same kernel loaded from the disk cache round differently (the
force pass, in the last bits), so a run and its --resume in another process
were not bit for bit the same (tests/test_cli_run.py, cold cache). Results do
not depend on the thread count: every parallel loop writes only its own
particle, or (the passes that compute each pair once, grid.chunk_plan) its own
range of particles in an order fixed by the particles alone, and the only
parallel reductions are max and integer sums, which are exact.
"""

import hashlib
import os
from pathlib import Path

import numba
from numba import njit


# the modules that hold jitted code or the constants it is compiled with (paths in the
# package): this file and the physics and solver packages
KERNEL_MODULES = ("jit.py",) + tuple(sorted(
    str(p.relative_to(Path(__file__).parent)) for folder in ("physics", "solver")
    for p in (Path(__file__).parent / folder).glob("*.py")))


def cache_dir() -> str:
    """Where compiled kernels are cached: one folder per version of the sphsim
    kernel sources (a hash of KERNEL_MODULES), so a cached kernel never outlives the code
    it was compiled from, even when only a constant in another module changed.
    SPHSIM_CACHE_DIR moves it (default ~/.cache/sphsim); NUMBA_CACHE_DIR, if
    set, wins."""
    h = hashlib.sha256(numba.__version__.encode())
    for name in KERNEL_MODULES:
        h.update(name.encode())
        h.update((Path(__file__).parent / name).read_bytes())
    base = os.environ.get("SPHSIM_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "sphsim")
    return os.path.join(base, f"numba-{h.hexdigest()[:16]}")


# Threads that wait at the end of a parallel loop spin briefly (GOMP_SPINCOUNT = 3,000
# turns of libgomp's wait loop) and then sleep: spinning until the next loop keeps a core
# from the thread still working on a busy machine, sleeping at once pays a wake-up per
# pass (measurements: benchmarks/PERF_LOG.md, #6 and #18).
# Set OMP_WAIT_POLICY or GOMP_SPINCOUNT to override.
if "OMP_WAIT_POLICY" not in os.environ:
    os.environ.setdefault("GOMP_SPINCOUNT", "3000")

if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = cache_dir()

FASTMATH = {"nsz", "arcp", "contract", "afn"}  # no "reassoc": see the module docstring
FLAGS = dict(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy", boundscheck=False)

jit = njit(**FLAGS)  # scalar helpers and serial loops
pjit = njit(parallel=True, **FLAGS)  # loops over particles (prange)
# a helper inlined into its caller by numba before typing, so that the choices it is passed
# as constants fold away (LLVM left the density pass's segment loop an out-of-line call
# with them as run-time arguments: 20 % of the pass; benchmarks/PERF_LOG.md #22)
inline = njit(inline="always", **FLAGS)
