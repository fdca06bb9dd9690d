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
from .eos import pressure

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
def plan_grid(box, dim, cmin, max_cells, periodic, dlo, dhi, reach, gi, gf):
    """Choose origin, cell counts and sizes (at least cmin = h / reach) from the bounding box."""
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
        na = max(1, int(ext / cmin))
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
            elif periodic[a] and gi[a] > 2 * reach + 1:
                na = max(2 * reach + 1, gi[a] // 2)
                gf[3 + a] = gf[3 + a] * na / gi[a]
                gi[a] = na
            ncell *= gi[a]
        if ncell > max_cells and all_minimal(gi, dim, periodic, reach):
            break
    for a in range(dim, 3):
        gi[a] = 1
        gf[a] = 0.0
        gf[3 + a] = 0.0
    gi[3] = ncell


@jit
def all_minimal(gi, dim, periodic, reach):
    for a in range(dim):
        if gi[a] > (2 * reach + 1 if periodic[a] else 1):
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


@jit
def kern(r2, prm, paper16):
    """W(r) / C, the density kernel without its constant; zero for r >= h.
    (Choices are plain arguments: a constant at every call site, so LLVM folds
    them, and no jitted function is captured in a closure, which would defeat
    numba's disk cache.)"""
    if paper16 == 2:  # Wendland C2 (density_kernel index 2), branch-free: q = 1 beyond h
        q = np.sqrt(min(r2, prm[L.H2]) * prm[L.IH2])
        one = q * 0 + 1
        d = one - q
        d2 = d * d
        return d2 * d2 * (one + 4 * q)
    if paper16 == 1:
        if r2 < prm[L.H2]:
            d = prm[L.H16] - r2 ** 0.8
            d2 = d * d
            return d2 * d2
        return r2 * 0
    d = max(prm[L.H2] - r2, r2 * 0)  # branch-free: most candidates fall outside h
    return d * d * d


@jit
def gap(f, o, cs):
    """Distance along one axis from a particle at fraction f of its cell to the
    cell o steps away (cells of size cs); 0 for its own cell."""
    if o > 0:
        return (o - f) * cs
    if o < 0:
        return (f + (-o - 1)) * cs
    return f * 0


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


def build_density_pass(ch: L.Choices, with_eos: bool):
    """The fused neighbour search + density pass for one set of choices.

    Cells are at least h / R wide (R = layout.REACH), so the stencil is
    (2R+1)^dim cells; the 2R+1 cells of a row along x are contiguous in the
    sorted order and are scanned as one range. With `with_eos` the pressure is
    computed in the same pass (the production step); without, the equation of
    state is its own phase (the paper's phase breakdown)."""
    DIM = ch.dim
    P0, P1, P2 = ch.periodic
    MIRROR = ch.mirror
    PAPER16 = ch.density_kernel  # 0 poly6, 1 paper16, 2 wendland
    R = L.REACH
    EOS = with_eos
    TAIT = ch.eos == L.EOS_TAIT
    CLAMP = ch.clamp

    @pjit
    def density_pass(pos, n, cstart, gi, gf, prm, nbr, nn, rho, prs):
        """rho[i] = sum_j m W(r_ij) over neighbours and wall ghosts; nbr[i, :nn[i]] the list.
        Returns the largest neighbour count (a count above nbr.shape[1] means overflow)."""
        kcap = nbr.shape[1]
        h = prm[L.H]
        h2 = prm[L.H2]
        mc = prm[L.MASS] * prm[L.CW]
        nx, ny, nz = gi[0], gi[1], gi[2]
        lx, ly, lz = gf[6], gf[7], gf[8]
        kmax = 0
        for i in prange(n):
            xi = pos[0, i]
            yi = pos[1, i]
            zi = pos[2, i] if DIM == 3 else xi * 0
            tx = (xi - gf[0]) * gf[3]
            ty = (yi - gf[1]) * gf[4]
            tz = (zi - gf[2]) * gf[5] if DIM == 3 else ty * 0
            cy = cell_coord(yi, gf[1], gf[4], ny)
            cz = cell_coord(zi, gf[2], gf[5], nz) if DIM == 3 else 0
            fy = ty - cy  # position inside its cell, in cell units
            fz = tz - cz
            csy = 1 / gf[4] if gf[4] > 0 else ty * 0
            csz = 1 / gf[5] if gf[5] > 0 else ty * 0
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
            acc = xi * 0
            k = 0
            kl = kcap - 1
            zlo, zhi = (-R, R + 1) if DIM == 3 else (0, 1)
            for oz in range(zlo, zhi):
                czz = cz + oz
                gz = ty * 0  # distance from i to this layer of cells along z
                if DIM == 3:
                    if P2:
                        czz = (czz + nz) % nz
                    elif czz < 0 or czz >= nz:
                        continue
                    gz = gap(fz, oz, csz)
                for oy in range(-R, R + 1):
                    cyy = cy + oy
                    if P1:
                        cyy = (cyy + ny) % ny
                    elif cyy < 0 or cyy >= ny:
                        continue
                    gy = gap(fy, oy, csy)
                    rem = h2 - gy * gy - gz * gz
                    if rem <= 0:  # this row of cells lies farther than h
                        continue
                    # the cells of the row within sqrt(rem) of xi along x
                    rx = np.sqrt(rem) * gf[3]
                    xa = int(np.floor(tx - rx))
                    xb = int(np.floor(tx + rx))
                    if not P0:
                        xa = max(xa, 0)
                        xb = min(xb, nx - 1)
                    row = (czz * ny + cyy) * nx
                    for cxu in range(xa, xb + 1) if P0 else range(0, 1):
                        if P0:
                            c0 = row + (cxu % nx + nx) % nx
                            s = cstart[c0]
                            e = cstart[c0 + 1]
                        else:
                            s = cstart[row + xa]
                            e = cstart[row + xb + 1]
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
                            # branch-free compaction: write always, advance if inside h
                            # (i itself is in its own list; the force pass skips it)
                            acc += kern(r2, prm, PAPER16)
                            nbr[i, min(k, kl)] = j
                            k += r2 < h2
                            if MIRROR and mask != 0:
                                # distance to j's mirror image across the walls in S
                                # (mirroring axis a changes r^2 by q_a = m_a^2 - d_a^2)
                                mx = xi + pos[0, j] - 2 * wx
                                my = yi + pos[1, j] - 2 * wy
                                mz = (zi + pos[2, j] - 2 * wz) if DIM == 3 else dx * 0
                                qx = mx * mx - dx * dx
                                qy = my * my - dy * dy
                                qz = mz * mz - dz * dz
                                S = mask
                                while S != 0:  # the nonempty subsets of mask, branch-free inside
                                    g2 = r2
                                    if S & 1:
                                        g2 += qx
                                    if S & 2:
                                        g2 += qy
                                    if S & 4:
                                        g2 += qz
                                    acc += kern(g2, prm, PAPER16)
                                    nbr[i, min(k, kl)] = j | (S << L.JBITS)
                                    k += g2 < h2
                                    S = (S - 1) & mask
            r = mc * acc
            rho[i] = r
            if EOS:
                prs[i] = pressure(r, prm, TAIT, CLAMP)
            nn[i] = min(k, kcap)
            kmax = max(kmax, k)
        return kmax

    return density_pass
