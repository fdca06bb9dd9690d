"""Uniform grid: binning by counting sort, reordering, the neighbour search
and the density pass over the neighbour lists.

The paper's Algorithm 1 sums the density inside the neighbour search. Here the
search builds lists that are kept over several steps (a Verlet skin,
kernel.skin), and the density is a pass over the lists, right after a build
and on every step between builds; summing inside the search measured slower
(the search visits 4-6 candidates per list entry; benchmarks/PERF_LOG.md).

The grid covers the particles' bounding box (the whole axis where periodic),
not the empty domain, with cells of at least the list cutoff (1 + skin) h; when that box would need more
cells than `max_cells` the cells grow, so memory follows the particle count,
never the domain's volume. Particles are reordered by cell at every list build
(stable counting sort), so neighbours sit close in memory and the order, and
so every result, is the same for any thread count. The binning and reordering
run on one thread: they run once per list build (about every 100 steps), took
as long on two threads as on one (80 ms at 10^6 particles), and a parallel
loop costs 1-2 s more to compile (benchmarks/PERF_LOG.md #30).

Grid description arrays: gi = [nx, ny, nz, ncells] (int64), gf = [ox, oy, oz,
1/cx, 1/cy, 1/cz, Lx, Ly, Lz] (float64), with L the periodic lengths.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import layout as L
from . import simd
from ..jit import inline, jit, pjit
from .simd import LANES, scan16_2d, scan16_3d
from .eos import pressure

assert L.REACH == 1  # scan_open visits the 3^dim cells around a point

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
def kern_constants(prm):
    """The numbers kern needs, read from prm once per particle (a loop that also stores
    would reload them for every entry: LLVM cannot tell the arrays apart)."""
    return (prm[L.H2], prm[L.IH2], prm[L.ONE], prm[L.FOUR], prm[L.H16], prm[L.P08], prm[L.ZERO])


@jit
def kern(r2, kc, paper16):
    """W(r) / C, the density kernel without its constant; zero for r >= h. kc:
    kern_constants, in the solver's precision. (Choices are plain
    arguments: a constant at every call site, so LLVM folds them, and no jitted
    function is captured in a closure, which would defeat numba's disk cache.)"""
    if paper16 == 2:  # Wendland C2 (density_kernel index 2), branch-free: q = 1 beyond h
        q = np.sqrt(min(r2, kc[0]) * kc[1])
        d = kc[2] - q
        d2 = d * d
        return d2 * d2 * (kc[2] + kc[3] * q)
    if paper16 == 1:
        if r2 < kc[0]:
            d = kc[4] - r2 ** kc[5]
            d2 = d * d
            return d2 * d2
        return kc[6]
    d = max(kc[0] - r2, kc[6])  # branch-free: most candidates fall outside h
    return d * d * d


@jit
def pack_row(pk, i, x, y, z, vel, p, ri, r, DIM):
    """pk[i] = (position, velocity, pressure term, 1/rho[, rho in 2D]): what the force pass
    reads of a neighbour, in one row (one cache line in float32 3D; separate arrays cost
    eight lines). forces.PACK_WIDTH slots. The pressure term is p / rho^2 with
    forces.pressure = "variational", else p (forces.force_segment)."""
    pk[i, 0] = x
    pk[i, 1] = y
    if DIM == 3:
        pk[i, 2] = z
    for a in range(DIM):
        pk[i, DIM + a] = vel[a, i]
    pk[i, 2 * DIM] = p
    pk[i, 2 * DIM + 1] = ri
    if DIM == 2:
        pk[i, 2 * DIM + 2] = r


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
def face_gaps(p, o, inv):
    """A point's cell along one axis, floor((p - o) inv) (outside the grid for a mirror
    image), and its squared distances to that cell's lower and upper faces (m^2)."""
    t = (p - o) * inv
    tf = np.floor(t)
    f = t - tf
    w = 1 / inv
    lo = f * w
    hi = (1 - f) * w
    return int(tf), lo * lo, hi * hi


@inline
def scan_open(pos, px, py, pz, tag, i, base, k, kl, nbr, cstart, gi, gf, prm, DIM, UPPER, VEC):
    """Append to row i of nbr (the entries from nbr[base] on) every particle j closer than
    the list cutoff to the point (px, py, pz), as j | tag, from slot k on, in a domain
    without periodic axes; returns the new count (which may pass the row's end: then kl,
    the row's last slot, is overwritten and the caller plans the rows anew).

    Cells are at least the cutoff wide, so the candidates lie in the 3^dim cells around
    the point's own; a row of them along x is one contiguous range of the sorted order.
    Rows farther than the cutoff are skipped and a row's first or last cell dropped by
    comparing the squared distances from the point to its cell's faces with what is
    left of the squared cutoff: no square root, floor or conversion per row (with them
    the search took 1.10-1.13x as long). The point may lie outside the grid (a
    particle's mirror image across a wall): cells are clipped to the grid. With UPPER
    (the point is particle i) only the particles j > i: the cells are visited in the
    order of their index, so the layers and rows of cells below i's are skipped and the
    rest of the scan starts after i, and the row comes out ascending. With VEC (an
    AVX-512 CPU) a row's candidates are tested sixteen at a time (simd.py) when the row
    has room for all of them. UPPER is a run-time value (it only sets where a scan
    starts), so the search calls scan_open at one site, for the particle and then its
    mirror images, and numba's IR inliner puts it there once: as a call (two dozen
    arguments, each array a structure) the search took 1.35x as long, and inlined at two
    sites (UPPER constant) it compiled 1.7x as long (benchmarks/PERF_LOG.md #32, #35)."""
    nx, ny, nz = gi[0], gi[1], gi[2]
    hc2 = prm[L.HC2]
    # the culling's reach a little beyond the cutoff (it may visit a cell more, never one
    # less: the candidates' own test, r^2 < hc2 in the solver's precision, makes the list)
    reach2 = np.float64(hc2) * (1 + 1e-5)
    cx, xl2, xh2 = face_gaps(px, gf[0], gf[3])
    cy, yl2, yh2 = face_gaps(py, gf[1], gf[4])
    cz, zl2, zh2 = 0, 0.0, 0.0
    if DIM == 3:
        cz, zl2, zh2 = face_gaps(pz, gf[2], gf[5])
    jmin = np.uint64(i + 1) if UPPER else np.uint64(0)
    za = max(cz - 1, 0)
    zb = min(cz + 1, nz - 1) if DIM == 3 else 0
    ya = max(cy - 1, 0)
    yb = min(cy + 1, ny - 1)
    cyi = 0
    if UPPER:  # i's own cell (cell_coord, as the binning: i lies in the grid)
        cyi = cell_coord(py, gf[1], gf[4], ny)
        if DIM == 3:
            za = max(za, cell_coord(pz, gf[2], gf[5], nz))
    for cz_ in range(za, zb + 1):
        gz2 = 0.0
        if DIM == 3:
            gz2 = zl2 if cz_ < cz else (zh2 if cz_ > cz else 0.0)
        y0 = ya
        if UPPER and (DIM == 2 or cz_ == za):  # i's own layer: the rows from i's on
            y0 = max(ya, cyi)
        for cy_ in range(y0, yb + 1):
            rem = reach2 - gz2 - (yl2 if cy_ < cy else (yh2 if cy_ > cy else 0.0))
            if rem <= 0:  # this row of cells lies beyond the cutoff
                continue
            xa = max(cx - 1 if xl2 < rem else cx, 0)
            xb = min(cx + 1 if xh2 < rem else cx, nx - 1)
            if xa > xb:
                continue
            row = (cz_ * ny + cy_) * nx
            # unsigned indices: a signed one gets numba's negative-index wraparound
            # test per load, which cost a fifth of the search (benchmarks/PERF_LOG.md)
            j0 = max(np.uint64(cstart[row + xa]), jmin)
            end = np.uint64(cstart[row + xb + 1])
            # with room for the whole row, sixteen at a time (the loop's test then does
            # not wait on the count)
            if VEC and j0 < end and np.uint64(k) + (end - j0) + np.uint64(LANES) <= np.uint64(kl):
                while j0 < end:
                    at = base + np.uint64(k)
                    if DIM == 3:
                        k += scan16_3d(pos, j0, end, px, py, pz, hc2, nbr, at, tag)
                    else:
                        k += scan16_2d(pos, j0, end, px, py, pz, hc2, nbr, at, tag)
                    j0 += np.uint64(LANES)
            for j in range(j0, end):
                dx = px - pos[0, j]
                dy = py - pos[1, j]
                if DIM == 3:
                    dz = pz - pos[2, j]
                    r2 = dx * dx + dy * dy + dz * dz
                else:
                    r2 = dx * dx + dy * dy
                # branch-free compaction: write always, advance if inside
                nbr[base + np.uint64(min(k, kl))] = np.int32(j) | tag
                k += r2 < hc2
    return k


@jit
def scan_point(pos, px, py, pz, tag, base, k, kl, nbr, cstart, gi, gf, prm, DIM, P0, P1, P2):
    """scan_open with periodic axes: every particle j closer than the list cutoff to the
    point (px, py, pz) by the minimum image, i itself included (the caller drops it).
    Whole layers and rows are culled by their distance, and the cells of a row along x
    within the remaining distance are one contiguous range of the sorted order (on a
    periodic x axis, cell by cell). The candidates are tested one at a time (the
    minimum image is scalar only)."""
    nx, ny, nz = gi[0], gi[1], gi[2]
    hc2 = prm[L.HC2]
    lx = prm[L.DHI] - prm[L.DLO]  # periodic lengths in the solver's precision
    ly = prm[L.DHI + 1] - prm[L.DLO + 1]
    lz = prm[L.DHI + 2] - prm[L.DLO + 2]
    tx = (px - gf[0]) * gf[3]
    ty = (py - gf[1]) * gf[4]
    tz = (pz - gf[2]) * gf[5] if DIM == 3 else ty * 0
    csy = 1 / gf[4] if gf[4] > 0 else ty * 0
    csz = 1 / gf[5] if gf[5] > 0 else ty * 0
    hc = np.sqrt(hc2)
    # the cells along y and z; on a periodic axis with fewer cells than the range,
    # every cell once (wrapping would visit one twice), unculled along that axis
    ya = int(np.floor(ty - hc * gf[4]))
    yb = int(np.floor(ty + hc * gf[4]))
    ally = False
    if not P1:
        ya = max(ya, 0)
        yb = min(yb, ny - 1)
    elif yb - ya + 1 >= ny:
        ya, yb, ally = 0, ny - 1, True
    za, zb = 0, 0
    allz = False
    if DIM == 3:
        za = int(np.floor(tz - hc * gf[5]))
        zb = int(np.floor(tz + hc * gf[5]))
        if not P2:
            za = max(za, 0)
            zb = min(zb, nz - 1)
        elif zb - za + 1 >= nz:
            za, zb, allz = 0, nz - 1, True
    for czu in range(za, zb + 1):
        czz = czu
        gz = ty * 0  # distance from the point to this layer of cells along z
        if DIM == 3:
            if P2:
                czz = (czu % nz + nz) % nz
            if not allz:
                gz = max(max(czu - tz, tz - (czu + 1)), gz) * csz
        for cyu in range(ya, yb + 1):
            cyy = (cyu % ny + ny) % ny if P1 else cyu
            gy = ty * 0
            if not ally:
                gy = max(max(cyu - ty, ty - (cyu + 1)), gy) * csy
            rem = hc2 - gy * gy - gz * gz
            if rem <= 0:  # this row of cells lies beyond the cutoff
                continue
            rx = np.sqrt(rem) * gf[3]
            xa = int(np.floor(tx - rx))
            xb = int(np.floor(tx + rx))
            if not P0:
                xa = max(xa, 0)
                xb = min(xb, nx - 1)
                if xa > xb:
                    continue
            elif xb - xa + 1 >= nx:
                xa, xb = 0, nx - 1
            row = (czz * ny + cyy) * nx
            for cxu in range(xa, xb + 1) if P0 else range(0, 1):
                if P0:
                    c0 = row + (cxu % nx + nx) % nx
                    s = cstart[c0]
                    e = cstart[c0 + 1]
                else:
                    s = cstart[row + xa]
                    e = cstart[row + xb + 1]
                for j in range(np.uint64(s), np.uint64(e)):
                    dx = px - pos[0, j]
                    dy = py - pos[1, j]
                    dz = pz - pos[2, j] if DIM == 3 else dx - dx
                    dx, dy, dz, r2 = min_image(dx, dy, dz, lx, ly, lz, DIM, P0, P1, P2)
                    # branch-free compaction: write always, advance if inside
                    nbr[base + np.uint64(min(k, kl))] = np.int32(j) | tag
                    k += r2 < hc2
    return k


def build_search_pass(ch: L.Choices):
    """The neighbour search for one set of choices: each particle's list of the
    particles (and wall ghosts) closer than the list cutoff (1 + skin) h, in its row
    nbr[off[i]:off[i] + nl[i]] (without periodic axes only the particles after i: each
    pair once; layout.py); the positions are copied to `ref` (the skin test measures
    motion from them).

    Cells are at least (1 + skin) h / R wide (R = layout.REACH), so a point's
    candidates lie in the (2R+1)^dim cells around it (scan_point). A particle
    within the cutoff of a wall also lists the real particles near each of its
    mirror images (across the walls in each nonempty subset S of those axes): j
    near i's image is j's image near i, the entry j | (S << 28). Searching around
    the image visits only the cells by the wall, where testing every candidate
    of i's own stencil against every image cost a third of the search
    (benchmarks/PERF_LOG.md)."""
    DIM = ch.dim
    P0, P1, P2 = ch.periodic
    MIRROR = ch.mirror
    JBITS = L.JBITS
    HALF = L.half_pairs(ch)
    VEC = simd.AVAILABLE  # (only without periodic axes: the minimum image is scalar only)

    @pjit
    def search_pass(pos, n, cstart, gi, gf, prm, nbr, off, need, nl, nr, ref, reg, size):
        """The rows are written chunk by chunk (plan_regions: rows [c size, (c + 1) size)
        into nbr[reg[c]:reg[c + 1]], one after another, row i from off[i]). Returns (how
        many chunks overflowed their region: then the regions must be planned anew from
        `need` and the search redone, the largest j - i over the real entries, with half
        pairs); need[i]: the entries row i needed (with periodic axes i itself counted
        too); nr[i]: where the ghost entries start in row i (layout.py)."""
        hc = prm[L.HC]
        wmax = 0
        over = 0
        dummy = nbr.size - 1  # where an overflowed chunk's rows are only counted
        for c in prange(reg.size - 1):
            ptr = reg[c]
            end = reg[c + 1]
            full = False
            for i in range(c * size, min(n, (c + 1) * size)):
                if full:  # count only: every candidate written to the one spare slot
                    base = np.uint64(dummy)
                    kcap = 1
                else:
                    base = np.uint64(ptr)
                    kcap = end - ptr
                off[i] = base
                kl = kcap - 1
                xi = pos[0, i]
                yi = pos[1, i]
                zi = pos[2, i] if DIM == 3 else prm[L.ZERO]
                ref[0, i] = xi
                ref[1, i] = yi
                if DIM == 3:
                    ref[2, i] = zi
                # the nearer wall on each non-periodic axis (the rule every pass uses),
                # mirrored across if within the cutoff: the axes in mask
                wx, wy, wz = prm[L.ZERO], prm[L.ZERO], prm[L.ZERO]
                mask = 0
                if MIRROR:
                    wx, wy, wz = walls_of(xi, yi, zi, prm, DIM, P0, P1, P2)
                    if not P0 and abs(xi - wx) < hc:
                        mask |= 1
                    if not P1 and abs(yi - wy) < hc:
                        mask |= 2
                    if DIM == 3 and not P2 and abs(zi - wz) < hc:
                        mask |= 4
                if HALF:
                    # the particle itself (S = 0: the particles j > i, ascending), then its
                    # image across the walls in each nonempty subset S of mask (all j): one
                    # call site, so scan_open is inlined once (benchmarks/PERF_LOG.md #35)
                    k = 0
                    S = 0
                    while True:
                        px, py, pz = mirror_point(xi, yi, zi, S, wx, wy, wz, DIM)
                        k = scan_open(pos, px, py, pz, S << JBITS, i, base, k, kl, nbr, cstart,
                                      gi, gf, prm, DIM, S == 0, VEC)
                        if S == 0:
                            kr = min(k, kcap)
                            if kr > 0 and not full:
                                wmax = max(wmax, nbr[base + np.uint64(kr - 1)] - i)
                            nr[i] = kr
                            S = mask
                        else:
                            S = (S - 1) & mask
                        if S == 0:
                            break
                    dropped = 0
                else:
                    # all but i itself
                    k = scan_point(pos, xi, yi, zi, 0, base, 0, kl, nbr, cstart, gi, gf, prm, DIM,
                                   P0, P1, P2)
                    kr = min(k, kcap)
                    dropped = 0  # i itself, taken out of a row that held it
                    for t in range(kr):
                        if nbr[base + np.uint64(t)] == i:
                            nbr[base + np.uint64(t)] = nbr[base + np.uint64(kr - 1)]
                            kr -= 1
                            k -= 1
                            dropped = 1
                            break
                    nr[i] = kr
                    S = mask
                    while S != 0:  # the nonempty subsets of mask
                        px, py, pz = mirror_point(xi, yi, zi, S, wx, wy, wz, DIM)
                        k = scan_point(pos, px, py, pz, S << JBITS, base, k, kl, nbr, cstart,
                                       gi, gf, prm, DIM, P0, P1, P2)
                        S = (S - 1) & mask
                nl[i] = min(k, kcap)
                # a row that filled the region's room had its last entry overwritten by
                # later candidates (so the count must stay below it), and dropping i must
                # not make it fit: the count includes i
                need[i] = k + dropped
                if not full:
                    if k + dropped >= kcap:
                        full = True
                        over += 1
                    else:
                        ptr += k
        return over, wmax

    return search_pass


SEARCH_ROWS = 256  # rows per chunk of the search (plan_regions)
MAX_REGIONS = 4096  # the most chunks (Stepper.reg holds their bounds)


def region_chunk(n: int) -> int:
    """Rows per chunk of the search: SEARCH_ROWS, more when n needs more than MAX_REGIONS
    chunks of that (the count depends on n only, never on the threads)."""
    return max(SEARCH_ROWS, -(-int(n) // MAX_REGIONS))


REGION_PAD = 64  # spare entries per chunk of the search, beyond one in 8 (plan_regions)


@jit
def plan_regions(need, n, size, pad, reg):
    """The search's chunk c (rows [c size, (c + 1) size)) writes its rows one after another
    into nbr[reg[c]:reg[c + 1]]: room for the entries its rows needed at the last build
    (need, moved with the particles by the sort), one in 8 more and pad + 1 (the counts
    change little from one build to the next, and a chunk's sum less than any row's: at
    1/16 the dam break's compressing lattice overflowed a chunk at most builds, at 1/8 at
    none after the first); returns the entries in all (reg[-1]). A chunk that outgrows its
    region makes the search plan them anew from the exact counts, which then fit (the one
    entry: the search needs a free slot). With the rows of each chunk packed, the list
    follows the mean row, not the longest."""
    reg[0] = 0
    for c in range(reg.size - 1):
        t = 0
        for i in range(c * size, min(n, (c + 1) * size)):
            t += max(need[i], 0)
        reg[c + 1] = reg[c] + t + t // 8 + max(pad, 0) + 1
    return reg[reg.size - 1]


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


@inline
def density_segment(base, a, m, b, GHOSTS, SCATTER, xi, yi, zi, wx, wy, wz, pos, nbr, prm, rho,
                    lx, ly, lz, DIM, P0, P1, P2, KERNEL):
    """The kernel sum over the entries a:b of a row (from nbr[base] on: particle i's is
    nbr[off[i]:]) at (xi, yi, zi), the segment reordered in place with its entries within
    h first (swap entry k with slot c where they differ, advance c if inside h); returns
    (sum, how many are within h). With SCATTER each term is also added to rho[j] (the
    kernel is symmetric: a pair is computed once).

    Entries a:m were within h at the last density (after a build: all of them): their
    kernel is computed without a test (most are still inside), and a swap is needed only
    once an entry of the row has left h. Entries m:b were not: most still are not, so
    their kernel, scatter and swap are made only once they have come within h, a branch
    that rarely turns; the others are only read. Both swaps used to be made for every
    entry (branch-free: a load and two stores): the pass took 1.08-1.10x as long
    without #36 (the entries m:b, the skin's shell) and 1.04-1.07x without #37 (a:m;
    benchmarks/PERF_LOG.md). Mirror code only in the ghost segment (GHOSTS; like the
    other choices, a constant at each call site)."""
    h2 = prm[L.H2]
    acc = prm[L.ZERO]
    kc = kern_constants(prm)
    # unsigned indices: no wraparound test per load (as in scan_point)
    row = np.uint64(base)
    c = np.uint64(a)
    for k in range(np.uint64(a), np.uint64(b)):
        e = nbr[row + k]
        j = np.uint32(e & L.JMASK)
        xj = pos[0, j]
        yj = pos[1, j]
        zj = pos[2, j] if DIM == 3 else kc[6]
        if GHOSTS:
            xj, yj, zj = mirror_point(xj, yj, zj, e >> L.JBITS, wx, wy, wz, DIM)
        dx, dy, dz, r2 = min_image(xi - xj, yi - yj, zi - zj, lx, ly, lz, DIM, P0, P1, P2)
        # (one loop: its body twice, a:m and m:b, compiled the pass 1.3x as long)
        if k < np.uint64(m) or r2 < h2:
            w = kern(r2, kc, KERNEL)
            acc += w
            if SCATTER:
                rho[j] += w
            if c != k:  # (until an entry of the row has left h, each is in its place)
                nbr[row + k] = nbr[row + c]
                nbr[row + c] = e
            c += np.uint64(r2 < h2)
    return acc, np.int64(c - np.uint64(a))


@inline
def density8_segment(base, b, GHOSTS, xi, yi, zi, wx, wy, wz, pk, nbr, prm, rho):
    """density_segment over the entries base:base + b of nbr, the real ones with SCATTER or
    (GHOSTS) the wall ghosts, in 3D with Wendland C2, eight at a time
    (simd.density8_3d[_ghost], up to simd.D8_MAX_ROW entries a call; pk flat, its rows'
    position slots current: layout.vector_density). The entries within h are then moved
    to the front in their order (reorder_by_bits), and only where one follows an entry
    beyond h: most rows are in order from the last step. The entries within h end as
    density_segment leaves them; those beyond h may stand in another order (it also
    swaps those that were within h at the last density). Returns (sum, how many are
    within h)."""
    at = np.uint64(base)
    end = np.uint64(b)
    acc = prm[L.ZERO]
    c = np.uint64(0)  # the entries within h so far
    q = np.uint64(0)
    while q < end:  # (a call's entries are not moved by the reordering before it)
        cnt = min(end - q, np.uint64(simd.D8_MAX_ROW))
        if GHOSTS:
            s, m, bits = simd.density8_3d_ghost(pk, rho, nbr, at + q, cnt, xi, yi, zi,
                                                prm[L.H2], prm[L.IH2], prm[L.ONE], prm[L.FOUR],
                                                L.JMASK, wx, wy, wz)
        else:
            s, m, bits = simd.density8_3d(pk, rho, nbr, at + q, cnt, xi, yi, zi, prm[L.H2],
                                          prm[L.IH2], prm[L.ONE], prm[L.FOUR], L.JMASK)
        acc += s
        # in place already when all before are within h and so is a run of these from the
        # first: bits + 1 a power of two (0 for all 64)
        if c != q or bits & (bits + np.uint64(1)) != np.uint64(0):
            c = reorder_by_bits(nbr, at, q, cnt, bits, c)
        else:
            c += m
        q += cnt
    return acc, np.int64(c)


@jit
def reorder_by_bits(nbr, at, q, cnt, bits, c):
    """Move the entries at + q .. at + q + cnt - 1 of nbr that are within h (bit k of bits:
    entry q + k is) to the front, in their order, each swapped with slot c where the two
    differ; c: the segment's entries before them within h. Returns c after them. A call
    of its own, not inlined: it runs for the rows whose order changed, and kept out of
    the pass it keeps the hot loop small."""
    for k in range(np.uint64(0), cnt):
        if (bits >> k) & np.uint64(1):
            if c != q + k:
                e = nbr[at + q + k]
                nbr[at + q + k] = nbr[at + c]
                nbr[at + c] = e
            c += np.uint64(1)
    return c


@jit
def lower_partners(nbr, off, nn, n, i, out):
    """With half pairs: the particles j < i that list i among their entries closer than
    h (i's lower neighbours, which i's row does not hold) into out; returns how many.
    With i < 0 it counts every particle's lower neighbours into out[:n] instead.
    Serial, for diagnostics and tests."""
    if i < 0:
        for k in range(n):
            out[k] = 0
    m = 0
    for j in range(n if i < 0 else i):
        for k in range(nn[j]):
            e = nbr[off[j] + k]
            if i < 0:
                out[e] += 1
            elif e == i:
                out[m] = j
                m += 1
    return m


NCOLOUR = 4  # colours of the half-pair passes' chunks (chunk_plan)
MAX_CHUNKS = 4096


def chunk_plan(n: int, reach: int, plan: np.ndarray) -> None:
    """plan = [S, K]: the chunks of the half-pair passes (density, forces), particles
    [c S, (c + 1) S) for c < K. A pair is computed by its lower index i and written to
    both; its upper j is at most `reach` (the search's largest j - i) past i, so with
    S >= reach / (NCOLOUR - 1) a chunk writes only to itself and the NCOLOUR - 1
    chunks after it, and the chunks of one colour (c mod NCOLOUR) never write to the
    same particle: they run in parallel, the colours one after another. K is rounded
    down to a multiple of 2 NCOLOUR where it can be (an even number of chunks per
    colour: two threads share each colour evenly). The plan depends on the particles
    and their order, never on the thread count, so neither do the sums."""
    n = int(n)
    smin = max(1, -(-int(reach) // (NCOLOUR - 1)), -(-n // MAX_CHUNKS))
    k = max(1, n // smin)  # the most chunks of at least smin particles
    if k >= 2 * NCOLOUR:
        k -= k % (2 * NCOLOUR)
    plan[0] = s = max(smin, -(-n // k))
    plan[1] = -(-n // s)


@jit
def chunk_tasks(nchunk, colour, NC):
    """How many parallel tasks the pass of this colour has. Colour k < NC - 1: its
    chunks k, k + NC, ... The last colour: task t runs chunk t NC - 1 (when it exists)
    and then finishes chunks t NC - 1 .. t NC + NC - 2 (finished_range): every pair
    that adds to them has then been computed (a chunk is added to only by the NC - 1
    chunks before it, and of those and itself only chunk t NC - 1 has the last
    colour), and no other task of this pass writes there."""
    if colour == NC - 1:
        return (nchunk + NC) // NC
    return (nchunk - colour + NC - 1) // NC


@jit
def task_chunk(t, colour, NC):
    """The chunk task t of this colour's pass runs (chunk_tasks; -1: none)."""
    return t * NC - 1 if colour == NC - 1 else colour + t * NC


@jit
def written_range(c, NC, size, n):
    """The particles chunk c writes to (itself and the NC - 1 chunks after it), which
    a chunk of colour 0 zeroes before it runs: no other chunk of colour 0 writes there,
    and the other colours come later."""
    return c * size, min(n, (c + NC) * size)


@jit
def finished_range(t, NC, size, nchunk, n):
    """The particles the last colour's task t finishes (chunk_tasks)."""
    a = max(t * NC - 1, 0) * size
    b = min(min(t * NC + NC - 1, nchunk) * size, n)
    return a, max(a, b)


def build_list_density_pass(ch: L.Choices, with_eos: bool, vector: bool = True):
    """The density between list builds: the same sum over the kept list (entries
    beyond h add nothing; Wendland C2's at most ~1e-29, the rounding of q = 1),
    reordering the real and the ghost segments of each row (layout.py) in place so that
    the entries now closer than h come first (nn[i] and ng[i] of them) for the force
    pass. Without periodic axes (layout.half_pairs)
    a row holds the particles after i, and each pair's term is added to both
    (chunk_plan). With `with_eos` the pressure is computed in the same pass. The real
    entries and the ghosts go eight at a time where layout.vector_density allows
    (density8_segment; vector=False: the scalar loop, for the tests)."""
    DIM = ch.dim
    P0, P1, P2 = ch.periodic
    MIRROR = ch.mirror
    PAPER16 = ch.density_kernel
    EOS = with_eos
    TAIT = ch.eos == L.EOS_TAIT
    CLAMP = ch.clamp
    VARIATIONAL = ch.variational
    HALF = L.half_pairs(ch)
    NC = NCOLOUR if HALF else 1
    V8 = vector and L.vector_density(ch)

    @pjit
    def list_density_pass(pos, vel, n, prm, nbr, off, nn, nr, ng, nl, rho, prs, pk, ref, plan):
        """Also fills pk, the force pass's packed rows (pack_row; without `with_eos`
        the pressure slot is left for forces.pack_pressure). plan: chunk_plan's."""
        z = prm[L.ZERO]
        mc = prm[L.MASS] * prm[L.CW]
        lx = prm[L.DHI] - prm[L.DLO]
        ly = prm[L.DHI + 1] - prm[L.DLO + 1]
        lz = prm[L.DHI + 2] - prm[L.DLO + 2]
        w0 = kern(z, kern_constants(prm), PAPER16)  # i itself
        size, nchunk = plan[0], plan[1]
        pkf = pk.reshape(pk.size)  # (a view) for density8_segment
        for colour in range(NC):
            for t in prange(chunk_tasks(nchunk, colour, NC)):
                c = task_chunk(t, colour, NC)
                if 0 <= c < nchunk:
                    if HALF and colour == 0:
                        a, b = written_range(c, NC, size, n)
                        for i in range(np.uint64(a), np.uint64(b)):
                            rho[i] = z
                    # unsigned: numba tests a signed index for a negative value on every
                    # access (a dozen per particle here); the pass took 0.74-0.80x as long
                    # without them at 100,000 particles (benchmarks/PERF_LOG.md #31)
                    for i in range(np.uint64(c * size), np.uint64(min(n, (c + 1) * size))):
                        xi = pos[0, i]
                        yi = pos[1, i]
                        zi = pos[2, i] if DIM == 3 else z
                        # nn[i], ng[i]: the entries within h at the last density (after a
                        # build the whole segments: Stepper.density)
                        if V8:
                            acc, m = density8_segment(off[i], nr[i], False, xi, yi, zi, z, z, z,
                                                      pkf, nbr, prm, rho)
                        else:
                            acc, m = density_segment(off[i], 0, min(nn[i], nr[i]), nr[i], False,
                                                     HALF, xi, yi, zi, z, z, z, pos, nbr, prm,
                                                     rho, lx, ly, lz, DIM, P0, P1, P2, PAPER16)
                        nn[i] = m
                        if MIRROR:
                            m = 0
                            if nl[i] > nr[i]:  # most particles are far from the walls
                                wx, wy, wz = walls_of(ref[0, i], ref[1, i], ref[DIM - 1, i],
                                                      prm, DIM, P0, P1, P2)
                                if V8:
                                    ga, m = density8_segment(off[i] + nr[i], nl[i] - nr[i], True,
                                                             xi, yi, zi, wx, wy, wz, pkf, nbr,
                                                             prm, rho)
                                else:
                                    ga, m = density_segment(off[i], nr[i],
                                                            min(nr[i] + ng[i], nl[i]), nl[i],
                                                            True, False, xi, yi, zi, wx, wy, wz,
                                                            pos, nbr, prm, rho, lx, ly, lz, DIM,
                                                            P0, P1, P2, PAPER16)
                                acc += ga
                            ng[i] = m
                        if HALF:
                            rho[i] += acc + w0
                        else:
                            rho[i] = acc + w0
                if colour == NC - 1:  # the chunks whose sums are now complete (chunk_tasks)
                    a, b = finished_range(t, NC, size, nchunk, n)
                    for i in range(np.uint64(a), np.uint64(b)):
                        r = mc * rho[i]
                        rho[i] = r
                        ri = prm[L.ONE] / r
                        p = z
                        if EOS:
                            p = pressure(r, prm, TAIT, CLAMP)
                            prs[i] = p
                            if VARIATIONAL:  # the force pass reads p / rho^2 (forces.py)
                                p = p * ri * ri
                        pack_row(pk, i, pos[0, i], pos[1, i], pos[2, i] if DIM == 3 else z,
                                 vel, p, ri, r, DIM)

    return list_density_pass
