"""Uniform grid: binning by counting sort, reordering, and the fused
density + neighbour-list pass (the paper's Algorithm 1).

The grid covers the particles' bounding box (the whole axis where periodic),
not the empty domain, with cells of at least h; when that box would need more
cells than `max_cells` the cells grow, so memory follows the particle count,
never the domain's volume. Particles are reordered by cell every step
(stable counting sort), so neighbours sit close in memory and the order, and
so every result, is the same for any thread count.

Grid description arrays: gi = [nx, ny, nz, ncells] (int64), gf = [ox, oy, oz,
1/cx, 1/cy, 1/cz, Lx, Ly, Lz] (float64), with L the periodic lengths.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import layout as L
from .jit import jit, pjit
from .kernels import w_paper16, w_poly6

NCHUNK = 64  # fixed chunking of the parallel bounding-box reduction (thread-count independent)


@pjit
def bounding_box(pos, n, part, out):
    """out[0, a] = min, out[1, a] = max of pos[a, :n]. Chunked, exact;
    part is scratch of shape (NCHUNK, 2, 3)."""
    dim = pos.shape[0]
    size = (n + NCHUNK - 1) // NCHUNK
    for c in prange(NCHUNK):
        s = c * size
        e = min(n, s + size)
        for a in range(dim):
            lo = np.inf
            hi = -np.inf
            for i in range(s, e):
                x = pos[a, i]
                if x < lo:
                    lo = x
                if x > hi:
                    hi = x
            part[c, 0, a] = lo
            part[c, 1, a] = hi
    for a in range(dim):
        lo = np.inf
        hi = -np.inf
        for c in range(NCHUNK):
            lo = min(lo, part[c, 0, a])
            hi = max(hi, part[c, 1, a])
        out[0, a] = lo
        out[1, a] = hi


@jit
def plan_grid(box, dim, h, max_cells, periodic, dlo, dhi, gi, gf):
    """Choose origin, cell counts and sizes from the bounding box."""
    ncell = 1
    for a in range(dim):
        lo = box[0, a]
        hi = box[1, a]
        if periodic[a]:
            lo = dlo[a]
            hi = dhi[a]
        # clip to the domain (particles never leave it; guards against bad values)
        lo = min(max(lo, dlo[a]), dhi[a])
        hi = max(min(hi, dhi[a]), lo)
        ext = hi - lo
        na = max(1, int(ext / h))
        gf[a] = lo
        gf[6 + a] = dhi[a] - dlo[a]
        gi[a] = na
        gf[3 + a] = na / ext if ext > 0 else 0.0
        ncell *= na
    # too many cells (a thin spread of particles over a large box): coarsen
    while ncell > max_cells:
        ncell = 1
        for a in range(dim):
            if not periodic[a] and gi[a] > 1:
                na = max(1, gi[a] // 2)
                gf[3 + a] = gf[3 + a] * na / gi[a]
                gi[a] = na
            elif periodic[a] and gi[a] > 3:
                na = max(3, gi[a] // 2)
                gf[3 + a] = gf[3 + a] * na / gi[a]
                gi[a] = na
            ncell *= gi[a]
        if ncell > max_cells and all_minimal(gi, dim, periodic):
            break
    for a in range(dim, 3):
        gi[a] = 1
        gf[a] = 0.0
        gf[3 + a] = 0.0
    gi[3] = ncell


@jit
def all_minimal(gi, dim, periodic):
    for a in range(dim):
        if gi[a] > (3 if periodic[a] else 1):
            return False
    return True


@jit
def cell_coord(x, o, inv, n):
    t = (x - o) * inv
    if not (t >= 0.0):  # also catches NaN
        return 0
    if t >= n:
        return n - 1
    return int(t)


@pjit
def assign_cells(pos, n, gi, gf, cell):
    dim = pos.shape[0]
    nx, ny = gi[0], gi[1]
    for i in prange(n):
        cx = cell_coord(pos[0, i], gf[0], gf[3], gi[0])
        cy = cell_coord(pos[1, i], gf[1], gf[4], gi[1])
        cz = cell_coord(pos[2, i], gf[2], gf[5], gi[2]) if dim == 3 else 0
        cell[i] = (cz * ny + cy) * nx + cx


@jit
def counting_sort(cell, n, ncell, cstart, perm):
    """Stable counting sort: cstart[c]..cstart[c+1] are the particles of cell c;
    perm[k] is the old index of the particle that goes to place k."""
    for c in range(ncell + 1):
        cstart[c] = 0
    for i in range(n):
        cstart[cell[i] + 1] += 1
    for c in range(ncell):
        cstart[c + 1] += cstart[c]
    # scatter in order (stable); cstart[c] serves as the cursor of cell c
    for i in range(n):
        c = cell[i]
        k = cstart[c]
        perm[k] = i
        cstart[c] = k + 1
    # cursors now sit at the cell ends; shift back to the starts
    for c in range(ncell, 0, -1):
        cstart[c] = cstart[c - 1]
    cstart[0] = 0


@pjit
def gather_vec(src, perm, n, dst):
    dim = src.shape[0]
    for k in prange(n):
        i = perm[k]
        for a in range(dim):
            dst[a, k] = src[a, i]


@pjit
def gather_int(src, perm, n, dst):
    for k in prange(n):
        dst[k] = src[perm[k]]


def build_density_pass(ch: L.Choices):
    """The fused neighbour search + density pass for one set of choices."""
    DIM = ch.dim
    P0, P1, P2 = ch.periodic
    MIRROR = ch.mirror
    PAPER16 = ch.density_kernel == 1
    NSUB = (1 << DIM) - 1  # nonempty subsets of axes

    @jit
    def kern(r2, prm):
        if PAPER16:
            return w_paper16(r2, prm[L.H16], prm[L.CW])
        return w_poly6(r2, prm[L.H2], prm[L.CW])

    @pjit
    def density_pass(pos, n, cstart, gi, gf, prm, nbr, nn, rho):
        """rho[i] = sum_j m W(r_ij) over neighbours and wall ghosts; nbr[i, :nn[i]] the list.
        Returns the largest neighbour count (a count above nbr.shape[1] means overflow)."""
        kcap = nbr.shape[1]
        h = prm[L.H]
        h2 = prm[L.H2]
        m = prm[L.MASS]
        w0 = prm[L.W0]
        nx, ny, nz = gi[0], gi[1], gi[2]
        lx, ly, lz = gf[6], gf[7], gf[8]
        kmax = 0
        for i in prange(n):
            xi = pos[0, i]
            yi = pos[1, i]
            zi = pos[2, i] if DIM == 3 else xi * 0
            cx = cell_coord(xi, gf[0], gf[3], nx)
            cy = cell_coord(yi, gf[1], gf[4], ny)
            cz = cell_coord(zi, gf[2], gf[5], nz) if DIM == 3 else 0
            # nearest wall on each non-periodic axis, if within h
            mask = 0
            wx = xi * 0
            wy = xi * 0
            wz = xi * 0
            if MIRROR:
                if not P0:
                    if xi - prm[L.DLO] < h:
                        mask |= 1
                        wx = prm[L.DLO]
                    elif prm[L.DHI] - xi < h:
                        mask |= 1
                        wx = prm[L.DHI]
                if not P1:
                    if yi - prm[L.DLO + 1] < h:
                        mask |= 2
                        wy = prm[L.DLO + 1]
                    elif prm[L.DHI + 1] - yi < h:
                        mask |= 2
                        wy = prm[L.DHI + 1]
                if DIM == 3 and not P2:
                    if zi - prm[L.DLO + 2] < h:
                        mask |= 4
                        wz = prm[L.DLO + 2]
                    elif prm[L.DHI + 2] - zi < h:
                        mask |= 4
                        wz = prm[L.DHI + 2]
            acc = w0  # self
            k = 0
            zlo, zhi = (-1, 2) if DIM == 3 else (0, 1)
            for oz in range(zlo, zhi):
                czz = cz + oz
                if DIM == 3:
                    if P2:
                        czz = (czz + nz) % nz
                    elif czz < 0 or czz >= nz:
                        continue
                for oy in range(-1, 2):
                    cyy = cy + oy
                    if P1:
                        cyy = (cyy + ny) % ny
                    elif cyy < 0 or cyy >= ny:
                        continue
                    row = (czz * ny + cyy) * nx
                    for ox in range(-1, 2) if P0 else range(0, 1):
                        if P0:
                            c0 = row + (cx + ox + nx) % nx
                            s = cstart[c0]
                            e = cstart[c0 + 1]
                        else:
                            s = cstart[row + max(cx - 1, 0)]
                            e = cstart[row + min(cx + 1, nx - 1) + 1]
                        for j in range(s, e):
                            dx = xi - pos[0, j]
                            dy = yi - pos[1, j]
                            dz = zi - pos[2, j] if DIM == 3 else dx * 0
                            if P0:
                                dx -= lx * np.round(dx / lx)
                            if P1:
                                dy -= ly * np.round(dy / ly)
                            if DIM == 3 and P2:
                                dz -= lz * np.round(dz / lz)
                            r2 = dx * dx + dy * dy + dz * dz
                            if r2 < h2 and j != i:
                                acc += kern(r2, prm)
                                if k < kcap:
                                    nbr[i, k] = j
                                k += 1
                            if MIRROR and mask != 0:
                                # distance to j's mirror image across the walls in S
                                gx = xi + pos[0, j] - 2 * wx
                                gy = yi + pos[1, j] - 2 * wy
                                gz = (zi + pos[2, j] - 2 * wz) if DIM == 3 else dx * 0
                                for S in range(1, NSUB + 1):
                                    if S & mask != S:
                                        continue
                                    ex = gx if S & 1 else dx
                                    ey = gy if S & 2 else dy
                                    ez = gz if S & 4 else dz
                                    g2 = ex * ex + ey * ey + ez * ez
                                    if g2 < h2:
                                        acc += kern(g2, prm)
                                        if k < kcap:
                                            nbr[i, k] = j | (S << L.JBITS)
                                        k += 1
            rho[i] = m * acc
            nn[i] = min(k, kcap)
            kmax = max(kmax, k)
        return kmax

    return density_pass
