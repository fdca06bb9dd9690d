"""The solver's state, grouped in named structures that the compiled passes take whole.

All arrays are allocated once, by the stepper, for the largest particle count the run
may reach (capacity); the first n entries are in use. Each structure is a NamedTuple of
arrays: numba passes it as one argument and reads its fields where they are used.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Particles(NamedTuple):
    """The particles (structure of arrays)."""

    pos: np.ndarray  # (dim, capacity) m
    vel: np.ndarray  # (dim, capacity) m/s
    acc: np.ndarray  # (capacity, layout.acc_width(dim)) m/s^2: a row per particle
    density: np.ndarray  # (capacity,) kg/m^dim
    pressure: np.ndarray  # (capacity,) Pa
    # (capacity, layout.PACK): what a neighbour reads of the particle, one row (a cache
    # line in float32 3D): position, velocity, pressure term, 1/rho[, rho] (density.pack_row)
    packed: np.ndarray
    flags: np.ndarray  # (capacity,) uint8: the watch's code (integrator.WATCH_CAUSES)
    # (capacity,) kg/m^dim/s: drho/dt of density.method = "continuity" (the force pass's);
    # the density pass's kernel sums there before it (size 1 with summed densities)
    drho: np.ndarray


class Lists(NamedTuple):
    """The neighbour lists (layout.py): particle i's row is
    entries[start[i]:start[i] + length[i]], its real neighbours first (entries :real[i],
    the first near[i] of them closer than h at the last density), then its wall ghosts
    (entries real[i]:length[i], the first near_ghosts[i] closer than h)."""

    entries: np.ndarray  # int32: j | S << layout.JBITS
    start: np.ndarray  # (capacity,) int64: where row i starts in entries
    length: np.ndarray  # (capacity,) int32
    real: np.ndarray  # (capacity,) int32
    near: np.ndarray  # (capacity,) int32
    near_ghosts: np.ndarray  # (capacity,) int32
    at_build: np.ndarray  # (dim, capacity): the positions at the last build (the skin test)
    chunks: np.ndarray  # (2,) int64: the half-pair passes' chunk size and count (chunks.py)


class Cells(NamedTuple):
    """The uniform grid of the last list build (grid.py): the particles are sorted by
    cell, and cell c holds the particles start[c]:start[c + 1]."""

    start: np.ndarray  # (cells + 1,) int32
    shape: np.ndarray  # (4,) int64: cells along x, y, z, and in all
    frame: np.ndarray  # (9,) float64: the origin, 1 / the cell sizes, the periodic lengths
