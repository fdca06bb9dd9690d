"""The uniform grid: the particles' bounding box, cells, and a counting sort by cell.

The grid covers the particles' bounding box (the whole axis where periodic), not the
empty domain, with cells of at least the list cutoff (1 + skin) h; when that box would
need more cells than `max_cells` the cells grow, so memory follows the particle count,
never the domain's volume. Particles are reordered by cell at every list build (stable
counting sort), so neighbours sit close in memory and the order, and so every result, is
the same for any thread count. The binning and reordering run on one thread: they run once
per list build (about every 100 steps), took as long on two threads as on one (80 ms at
10^6 particles), and a parallel loop costs 1-2 s more to compile (benchmarks/PERF_LOG.md
#30). The neighbour search over the grid is search.py.

The grid's description (state.Cells): shape = [nx, ny, nz, ncells] (int64), frame = [ox,
oy, oz, 1/cx, 1/cy, 1/cz, Lx, Ly, Lz] (float64), with L the periodic lengths.
"""

from __future__ import annotations

import numpy as np

from ..jit import jit

NCHUNK = 64  # fixed chunking of the update pass's parallel reduction (thread-count independent)


@jit
def bounding_box(pos, n, part, out):
    """out[0, a] = min, out[1, a] = max of pos[a, :n]. Chunked, exact;
    part is scratch of shape (NCHUNK, 2, 3)."""
    dim = pos.shape[0]
    size = (n + NCHUNK - 1) // NCHUNK
    for c in range(NCHUNK):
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
        # cells at least cmin wide: a box thinner than one cell gets one of cmin, not of
        # its own width (a width of 1e-190 m made the search's cell ranges overflow int64
        # and skip every candidate)
        gf[3 + a] = na / max(ext, na * cmin)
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
def assign_cells(pos, n, gi, gf, cell):
    dim = pos.shape[0]
    nx, ny = gi[0], gi[1]
    for i in range(n):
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


@jit
def gather_vec(src, perm, n, dst):
    dim = src.shape[0]
    for k in range(n):
        i = perm[k]
        for a in range(dim):
            dst[a, k] = src[a, i]


@jit
def gather_int(src, perm, n, dst):
    for k in range(n):
        dst[k] = src[perm[k]]
