"""Walls, mirror images and periodic images: the geometry every pass shares.

A particle near a wall sees the mirror images (ghosts) of its neighbours across the nearer
wall on each axis (layout.py describes the list entries that name them); on a periodic axis
separations wrap to the nearest image.
"""

from __future__ import annotations

import numpy as np

from . import layout as L
from ..jit import jit


@jit
def nearer_wall(x, lo, hi):
    """The wall a particle at x mirrors across on one axis: the nearer of the two."""
    return lo if x - lo < hi - x else hi


@jit
def walls_of(xi, yi, zi, prm, DIM, P0, P1, P2):
    """The nearer wall on each non-periodic axis (0 on periodic ones) of a particle
    at (xi, yi, zi): the walls its ghost entries are mirrored across. The passes
    that use the kept lists pass the position at the list build (ref), so the
    choice stays the search's even if the particle has since crossed the middle
    of a narrow domain."""
    wx = prm[L.ZERO]
    wy = prm[L.ZERO]
    wz = prm[L.ZERO]
    if not P0:
        wx = nearer_wall(xi, prm[L.DLO], prm[L.DHI])
    if not P1:
        wy = nearer_wall(yi, prm[L.DLO + 1], prm[L.DHI + 1])
    if DIM == 3 and not P2:
        wz = nearer_wall(zi, prm[L.DLO + 2], prm[L.DHI + 2])
    return wx, wy, wz


@jit
def min_image(dx, dy, dz, lx, ly, lz, DIM, P0, P1, P2):
    """The separation wrapped to the nearest image on periodic axes, and its square.
    (np.rint, not np.round: numba's np.round of a float32 is a float64.)"""
    if P0:
        dx -= lx * np.rint(dx / lx)
    if P1:
        dy -= ly * np.rint(dy / ly)
    if DIM == 3 and P2:
        dz -= lz * np.rint(dz / lz)
    return dx, dy, dz, dx * dx + dy * dy + dz * dz


@jit
def mirror_point(xj, yj, zj, S, wx, wy, wz, DIM):
    """(xj, yj, zj) mirrored across the walls (wx, wy, wz) on the axes in S."""
    if S & 1:
        xj = wx + wx - xj
    if S & 2:
        yj = wy + wy - yj
    if DIM == 3 and S & 4:
        zj = wz + wz - zj
    return xj, yj, zj
