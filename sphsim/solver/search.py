"""The neighbour search: each particle's list of the particles (and wall ghosts) closer
than the list cutoff (1 + skin) h, built over the uniform grid (grid.py) when the lists may
miss a pair, and kept between builds (layout.py describes the rows; state.Lists holds them).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import layout as L
from . import simd
from .geometry import min_image, mirror_point, walls_of
from .grid import cell_coord
from ..jit import inline, jit, pjit
from .simd import LANES, scan16_2d, scan16_3d

assert L.REACH == 1  # scan_open visits the 3^dim cells around a point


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
def scan_open(pos, point, tag, i, base, k, kl, nbr, cells, prm, DIM, UPPER, VEC):
    """Append to row i of nbr (the entries from nbr[base] on) every particle j closer than
    the list cutoff to the point (px, py, pz), as j | tag, from slot k on, in a domain
    without periodic axes; returns the new count (which may pass the row's end: then kl,
    the row's last slot, is overwritten and the caller plans the rows anew).

    Cells are at least the cutoff wide, so the candidates lie in the 3^dim cells around
    the point's own; a row of them along x is one contiguous range of the sorted order.
    Rows farther than the cutoff are skipped and a row's first or last cell dropped by
    comparing the squared distances from the point to its cell's faces with what is
    left of the squared cutoff: no square root, floor or conversion per row (with them
    the search was slower: benchmarks/PERF_LOG.md). The point may lie outside the grid (a
    particle's mirror image across a wall): cells are clipped to the grid. With UPPER
    (the point is particle i) only the particles j > i: the cells are visited in the
    order of their index, so the layers and rows of cells below i's are skipped and the
    rest of the scan starts after i, and the row comes out ascending. With VEC (an
    AVX-512 CPU) a row's candidates are tested sixteen at a time (simd.py) when the row
    has room for all of them. UPPER is a run-time value (it only sets where a scan
    starts), so the search calls scan_open at one site, for the particle and then its
    mirror images, and numba's IR inliner puts it there once: as a call (two dozen
    arguments, each array a structure) the search was slower, and inlined at two sites
    (UPPER constant) it compiled much longer (benchmarks/PERF_LOG.md #32, #35).
    cells: state.Cells."""
    px, py, pz = point
    cstart, gi, gf = cells.start, cells.shape, cells.frame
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
def scan_point(pos, point, tag, base, k, kl, nbr, cells, prm, DIM, PER):
    """scan_open with periodic axes: every particle j closer than the list cutoff to the
    point (px, py, pz) by the minimum image, i itself included (the caller drops it).
    Whole layers and rows are culled by their distance, and the cells of a row along x
    within the remaining distance are one contiguous range of the sorted order (on a
    periodic x axis, cell by cell). The candidates are tested one at a time (the
    minimum image is scalar only). PER: the periodic axes."""
    px, py, pz = point
    P0, P1, P2 = PER
    cstart, gi, gf = cells.start, cells.shape, cells.frame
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
    def search_pass(pos, n, cells, prm, ls, need, reg, size):
        """The rows are written chunk by chunk (plan_regions: rows [c size, (c + 1) size)
        into nbr[reg[c]:reg[c + 1]], one after another, row i from off[i]). Returns (how
        many chunks overflowed their region: then the regions must be planned anew from
        `need` and the search redone, the largest j - i over the real entries, with half
        pairs); need[i]: the entries row i needed (with periodic axes i itself counted
        too); ls.real[i]: where the ghost entries start in row i (layout.py). cells:
        state.Cells, ls: state.Lists."""
        nbr, off, nl, nr, ref = ls.entries, ls.start, ls.length, ls.real, ls.at_build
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
                        k = scan_open(pos, (px, py, pz), S << JBITS, i, base, k, kl, nbr, cells,
                                      prm, DIM, S == 0, VEC)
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
                    k = scan_point(pos, (xi, yi, zi), 0, base, 0, kl, nbr, cells, prm, DIM,
                                   (P0, P1, P2))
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
                        k = scan_point(pos, (px, py, pz), S << JBITS, base, k, kl, nbr, cells,
                                       prm, DIM, (P0, P1, P2))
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
