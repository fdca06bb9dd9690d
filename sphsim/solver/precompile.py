"""A cold start's compiling, shared out over the cores.

numba compiles a pass on one core, the first time it is called, and a step calls its
passes one after another: a cold start (an empty cache, a new version, new scene
choices) compiled the dam break's for about 30-40 s on one core of a 2-core Xeon. Here
the first step's calls (Stepper.compile_units: the grid's two parts, the search, the
density, the forces, the update) are shared out by their usual compile time over this
process and up to WORKERS - 1 helper processes, each calling its share on a stepper
with no particles (Stepper.scratch), which compiles it into numba's disk cache and
computes nothing. This process then loads the helpers' share from the cache (a fraction
of a second) and has compiled its own.

The cache is the usual one (jit.py), so nothing here changes what runs: a helper that
fails or is killed costs only time (this process then compiles what is missing at its
first call). A marker file per set of choices (in the cache folder, keyed also by the
CPU numba compiles for) says the cache holds them: a warm start checks one file and
starts no process. SPHSIM_COMPILE_WORKERS sets the number of processes (1: compile in
this process only; default: the cores this process may use, at most 4).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..jit import KERNEL_MODULES

WORKERS = 4  # at most this many processes by default (the largest part bounds the gain)
# the parts' usual compile times (s, the 3D dam break, 2-core Xeon 2.0 GHz, numba 0.68,
# each part alone in a process that has compiled something first, the medians of three
# rounds; a process's first compile costs some 1.5 s more, whichever part it is, so it is
# left out): for sharing them out.
# Measured again after each change to a pass (benchmarks/PERF_LOG.md #35: these had
# drifted, and the cold start with them; density 6.5 after #38, scaled from a slow hour)
COST = {"search": 11.0, "density": 6.5, "forces": 5.5, "update": 3.5, "cells": 2.0,
        "reorder": 0.5, "pair_forces": 15.0, "pressure": 1.0, "gravity": 2.3, "walls": 2.5,
        "watch": 1.5}
HELPER_START = 1.5  # s a helper process takes to start (Python, numpy, numba)
TIMEOUT = 900.0  # s to wait for a helper before compiling its share here


def workers() -> int:
    """How many processes compile a cold start (SPHSIM_COMPILE_WORKERS, else the cores
    this process may run on, at most WORKERS)."""
    v = os.environ.get("SPHSIM_COMPILE_WORKERS", "").strip()
    if v:
        try:
            k = int(v)
        except ValueError:
            k = 0
        if k < 1:
            raise InputError(f"SPHSIM_COMPILE_WORKERS={v!r}: give the number of processes that "
                             "compile a cold start, a whole number from 1 (this process only), "
                             f"or unset it for the default (the cores, at most {WORKERS})")
        return k
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(cores, WORKERS))


def share(units, k: int) -> list[list[str]]:
    """The parts in k shares of about equal compile time (the largest first, each to the
    least loaded share); share 0 is this process's, the others start HELPER_START late."""
    loads = [0.0] + [HELPER_START] * (k - 1)
    shares: list[list[str]] = [[] for _ in range(k)]
    for name in sorted(units, key=lambda u: -COST.get(u, 5.0)):
        i = int(np.argmin(loads))
        shares[i].append(name)
        loads[i] += COST.get(name, 5.0)
    return [s for s in shares if s] if k > 1 else [list(units)]


def _cache_dir() -> Path | None:
    import numba

    d = getattr(numba.config, "CACHE_DIR", "")
    return Path(d) if d else None


def package_folder() -> Path:
    """The folder of this sphsim package (numba keys its cache entries by their source files)."""
    return Path(__file__).resolve().parents[1]


def marker(stepper) -> Path | None:
    """The file that says numba's cache holds this stepper's passes (None: no cache)."""
    d = _cache_dir()
    if d is None or os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        return None
    try:
        from numba.core.registry import cpu_target

        cpu = repr(cpu_target.target_context.codegen().magic_tuple())
    except Exception:  # (an internal of numba's that moved: key without it)
        cpu = ""
    # numba keys its cache entries by the source files' paths and modification times: a
    # copy of the same sources elsewhere, or reinstalled, has none of this copy's entries
    here = package_folder()
    stamps = tuple((n, (here / n).stat().st_mtime_ns) for n in KERNEL_MODULES)
    key = repr((tuple(stepper.ch), stepper.dtype.str, stepper.phased, stepper.scheme.name, cpu,
                str(here), stamps))
    return d / "sphsim-compiled" / hashlib.sha256(key.encode()).hexdigest()[:24]


def cold(stepper) -> bool:
    """Whether the stepper's first pass will compile (its marker is missing)."""
    mark = marker(stepper)
    return mark is not None and not mark.exists()


def prepare(stepper) -> dict:
    """Compile the stepper's passes, over several processes where the cache lacks them
    (the module docstring). Returns what was done (Stepper.compile_report)."""
    t0 = time.perf_counter()
    mark = marker(stepper)
    k = workers()
    if mark is None or mark.exists():
        return dict(processes=1, shares=[], failed=[], errors=[], seconds=0.0)
    scratch = stepper.scratch()
    units = scratch.compile_units()
    shares = share(units, k)
    job = dict(ch=tuple(stepper.ch), prm=stepper.prm, obst=stepper.obst, phased=stepper.phased,
               scheme=stepper.scheme.name)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(_cache_dir()), SPHSIM_COMPILE_WORKERS="1")
    # the helper must import this very sphsim: numba keys its cache by the source files'
    # paths, so another copy (a source tree in the working folder, found first by
    # `python -m`) would compile into entries this process never reads. It starts in
    # the folder that holds this package (first on its path under `-m`), and checks
    # (_helper)
    here = package_folder()
    root = str(here.parent)
    job["package"] = str(here)
    helpers = []
    for part in shares[1:]:
        try:
            err = tempfile.TemporaryFile()
            p = subprocess.Popen([sys.executable, "-m", "sphsim.solver.compile_helper"], env=env, cwd=root,
                                 stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=err)
        except OSError:
            err.close()
            continue  # (no process: this one compiles that share at its first call)
        helpers.append((p, part, err))
        try:
            p.stdin.write(pickle.dumps(dict(job, units=part)))
            p.stdin.close()
        except OSError:
            pass  # (it has exited already: reported below)
    for name in shares[0]:
        units[name]()
    failed: list[str] = []
    errors: list[str] = []
    for p, part, err in helpers:
        try:
            p.wait(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        if p.returncode != 0:
            failed += part
            err.seek(0)
            lines = err.read().decode(errors="replace").strip().splitlines()
            errors.append(lines[-1] if lines else f"exit status {p.returncode}")
        err.close()
    report = dict(processes=1 + len(helpers), shares=shares, failed=failed, errors=errors,
                  seconds=time.perf_counter() - t0)
    if not failed and len(helpers) == len(shares) - 1:
        try:
            mark.parent.mkdir(parents=True, exist_ok=True)
            mark.write_text(repr(report) + "\n")
        except OSError:
            pass
    return report
