"""The density and pressure phases: the kernel sum over the neighbour lists, the equation
of state, and the packed rows the force pass reads.

The paper's Algorithm 1 sums the density inside the neighbour search. Here the search
builds lists that are kept over several steps (a Verlet skin, kernel.skin), and the
density is a pass over the lists, right after a build and on every step between builds;
summing inside the search measured slower (the search visits 4-6 candidates per list
entry; benchmarks/PERF_LOG.md). The pass reorders each row so that its entries now closer
than h come first, for the force pass. In the production step the equation of state runs
in the same pass (the pressure phase fused into the density phase: wcsph.py).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import layout as L
from . import simd
from .chunks import NCOLOUR, chunk_tasks, finished_range, task_chunk, written_range
from .geometry import min_image, mirror_point, walls_of
from ..jit import inline, jit, pjit
from ..physics import diffusion
from ..physics import eos as eos_terms
from ..physics import kernels
from ..physics import pressure as pressure_terms


@jit
def pack_row(pk, i, x, y, z, vel, t, ri, r, DIM):
    """pk[i] = (position, velocity, pressure term, 1/rho[, rho in 2D]): what the force pass
    reads of a neighbour, in one row (one cache line in float32 3D; separate arrays cost
    eight lines). layout.PACK slots. The pressure term is the pressure form's
    (physics/pressure.py: p / rho^2 for "variational", p for "sum")."""
    pk[i, 0] = x
    pk[i, 1] = y
    if DIM == 3:
        pk[i, 2] = z
    for a in range(DIM):
        pk[i, DIM + a] = vel[a, i]
    pk[i, 2 * DIM] = t
    pk[i, 2 * DIM + 1] = ri
    if DIM == 2:
        pk[i, 2 * DIM + 2] = r


@inline
def pressure_of(T, rho, prm, CLAMP):
    """p(rho) [Pa] of the chosen equation of state (TERMS "eos=..."), clamped at 0 with
    eos.clamp_negative."""
    p = eos_terms.pressure(T, rho, L.block(prm, L.EOS_AT))
    if CLAMP:
        p = max(p, prm[L.ZERO])
    return p


@inline
def density_segment(T, row, a, m, b, GHOSTS, SCATTER, at, walls, pos, nbr, prm, rho, lengths,
                    DIM, PER):
    """The kernel sum (w / C of the chosen kernel) over the entries a:b of a row (from
    nbr[row] on: particle i's is nbr[start[i]:]) at the point `at` = (x, y, z), the segment
    reordered in place with its entries within h first (swap entry k with slot c where they
    differ, advance c if inside h); returns (sum, how many are within h). With SCATTER each
    term is also added to rho[j] (the kernel is symmetric: a pair is computed once).

    Entries a:m were within h at the last density (after a build: all of them): their
    kernel is computed without a test (most are still inside), and a swap is needed only
    once an entry of the row has left h. Entries m:b were not: most still are not, so their
    kernel, scatter and swap are made only once they have come within h, a branch that
    rarely turns; the others are only read (benchmarks/PERF_LOG.md #36, #37). Mirror code
    only in the ghost segment (GHOSTS, across `walls`; like the other choices, a constant at
    each call site). lengths: the periodic lengths, PER: the periodic axes."""
    h2 = prm[L.H2]
    acc = prm[L.ZERO]
    kc = L.block(prm, L.KERNEL)
    xi, yi, zi = at
    wx, wy, wz = walls
    lx, ly, lz = lengths
    P0, P1, P2 = PER
    # unsigned indices: no wraparound test per load (as in the search)
    base = np.uint64(row)
    c = np.uint64(a)
    for k in range(np.uint64(a), np.uint64(b)):
        e = nbr[base + k]
        j = np.uint32(e & L.JMASK)
        xj = pos[0, j]
        yj = pos[1, j]
        zj = pos[2, j] if DIM == 3 else prm[L.ZERO]
        if GHOSTS:
            xj, yj, zj = mirror_point(xj, yj, zj, e >> L.JBITS, wx, wy, wz, DIM)
        dx, dy, dz, r2 = min_image(xi - xj, yi - yj, zi - zj, lx, ly, lz, DIM, P0, P1, P2)
        # (one loop: its body twice, a:m and m:b, compiled much longer)
        if k < np.uint64(m) or r2 < h2:
            w = kernels.w(T, r2, kc)
            acc += w
            if SCATTER:
                rho[j] += w
            if c != k:  # (until an entry of the row has left h, each is in its place)
                nbr[base + k] = nbr[base + c]
                nbr[base + c] = e
            c += np.uint64(r2 < h2)
    return acc, np.int64(c - np.uint64(a))


@inline
def density8_segment(row, b, GHOSTS, at, walls, pk, nbr, prm, rho):
    """density_segment over the entries row:row + b of nbr, the real ones with SCATTER or
    (GHOSTS) the wall ghosts, in 3D with Wendland C2, eight at a time
    (simd.density8_3d[_ghost], up to simd.D8_MAX_ROW entries a call; pk flat, its rows'
    position slots current: layout.vector_density). The entries within h are then moved
    to the front in their order (reorder_by_bits), and only where one follows an entry
    beyond h: most rows are in order from the last step. The entries within h end as
    density_segment leaves them; those beyond h may stand in another order (it also
    swaps those that were within h at the last density). Returns (sum, how many are
    within h)."""
    xi, yi, zi = at
    wx, wy, wz = walls
    first = np.uint64(row)
    end = np.uint64(b)
    acc = prm[L.ZERO]
    c = np.uint64(0)  # the entries within h so far
    q = np.uint64(0)
    while q < end:  # (a call's entries are not moved by the reordering before it)
        cnt = min(end - q, np.uint64(simd.D8_MAX_ROW))
        if GHOSTS:
            s, m, bits = simd.density8_3d_ghost(pk, rho, nbr, first + q, cnt, xi, yi, zi,
                                                prm[L.H2], prm[L.IH2], prm[L.ONE], prm[L.FOUR],
                                                L.JMASK, wx, wy, wz)
        else:
            s, m, bits = simd.density8_3d(pk, rho, nbr, first + q, cnt, xi, yi, zi, prm[L.H2],
                                          prm[L.IH2], prm[L.ONE], prm[L.FOUR], L.JMASK)
        acc += s
        # in place already when all before are within h and so is a run of these from the
        # first: bits + 1 a power of two (0 for all 64)
        if c != q or bits & (bits + np.uint64(1)) != np.uint64(0):
            c = reorder_by_bits(nbr, first, q, cnt, bits, c)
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
def continuity_segment(T, row, a, b, GHOSTS, SCATTER, NOSLIP, DIFF, at, vi, rhoi, walls, pos,
                       vel, dens, nbr, prm, drho, DIM):
    """drho_i/dt over the entries a:b of a row (those within h, after density_segment moved
    them to its front): -m sum_j (v_ij . x_ij) G_ij, G = |grad W| / r (the pressure force's
    gradient), and with DIFF the density diffusion (physics/diffusion.py) of the real pairs;
    with SCATTER j's share is added to drho[j] (a pair computed once). Wall ghosts (GHOSTS,
    across `walls`) have j's density and a mirrored velocity, as in the force pass."""
    z = prm[L.ZERO]
    m = prm[L.MASS]
    one = prm[L.ONE]
    g = L.block(prm, L.GRADIENT)
    kd = L.block(prm, L.DIFFUSION_AT)
    xi, yi, zi = at
    vxi, vyi, vzi = vi
    wx, wy, wz = walls
    gx, gy, gz = prm[L.G], prm[L.G + 1], prm[L.G + 2]
    acc = z
    base = np.uint64(row)
    for k in range(np.uint64(a), np.uint64(b)):
        e = nbr[base + k]
        j = np.uint32(e & L.JMASK)
        xj = pos[0, j]
        yj = pos[1, j]
        zj = pos[2, j] if DIM == 3 else z
        vxj = vel[0, j]
        vyj = vel[1, j]
        vzj = vel[2, j] if DIM == 3 else z
        if GHOSTS:
            S = e >> L.JBITS
            xj, yj, zj = mirror_point(xj, yj, zj, S, wx, wy, wz, DIM)
            if NOSLIP:
                vxj = -vxj
                vyj = -vyj
                vzj = -vzj
            else:
                vxj, vyj, vzj = mirror_point(vxj, vyj, vzj, S, z, z, z, DIM)
        dx = xi - xj
        dy = yi - yj
        dz = zi - zj
        r2 = dx * dx + dy * dy + dz * dz
        if r2 > prm[L.TINY2]:
            gr = kernels.grad(T, np.sqrt(r2), g)
            d = -m * ((vxi - vxj) * dx + (vyi - vyj) * dy + (vzi - vzj) * dz) * gr
            dj = d
            if DIFF:
                rhoj = dens[j]
                gzij = -(gx * dx + gy * dy + gz * dz)
                d += diffusion.pair(T, rhoi, rhoj, gzij, kd) * gr * m / rhoj
                dj += diffusion.pair(T, rhoj, rhoi, -gzij, kd) * gr * m / rhoi
            acc += d
            if SCATTER:
                drho[j] += dj
    return acc


def build_density_pass(ch: L.Choices, with_pressure: bool, vector: bool = True,
                       summation: bool = False):
    """The density phase (and with `with_pressure` the pressure phase, fused): the kernel
    sum over the kept lists (entries beyond h add nothing; Wendland C2's at most ~1e-29, the
    rounding of q = 1), reordering the real and the ghost segments of each row (layout.py)
    in place so that the entries now closer than h come first (near and near_ghosts of
    them) for the force pass. Without periodic axes (layout.half_pairs) a row holds the
    particles after i, and each pair's term is added to both (chunks.chunk_plan). The real
    entries and the ghosts go eight at a time where layout.vector_density allows
    (density8_segment; vector=False: the scalar loop, for the tests). Also fills the packed
    rows (pack_row; without the pressure phase their pressure term is left to
    build_pressure_pass).

    With the continuity equation (density.method, ch.continuity) the rows are reordered as
    ever, but the kernel sums are not kept: each pair adds to drho/dt instead
    (continuity_segment), with the particles' velocities now, and each density then
    advances by the last step's dt (prm[DT_LAST]) before its pressure is taken, so the
    densities move with the velocities as the positions do (symplectic Euler: summed in the
    force pass with the old velocities, the acoustic modes grew and a resting tank broke
    up within 0.1 s). `summation`: the pass that sums the densities instead (their start)."""
    T = ch.terms
    DIM = ch.dim
    P0, P1, P2 = ch.periodic
    MIRROR = ch.mirror
    PRESSURE = with_pressure
    CLAMP = ch.clamp
    HALF = L.half_pairs(ch)
    NC = NCOLOUR if HALF else 1
    V8 = vector and L.vector_density(ch)
    CONT = ch.continuity and not summation
    DIFF = CONT and ch.diffusion != "none"
    NOSLIP = ch.noslip
    SCAT = HALF and not CONT  # the kernel sums scattered to j (with CONT: not kept)

    @pjit
    def density_pass(P, ls, n, prm):
        """P: state.Particles, ls: state.Lists (their chunk plan: chunks.chunk_plan's)."""
        # (the structures' arrays taken out here: written through a field inside the
        # parallel loop, numba's parfor wrote to a copy)
        pos, vel, rho, prs, pk, drho = P.pos, P.vel, P.density, P.pressure, P.packed, P.drho
        dtl = prm[L.DT_LAST]
        nbr, off, nn, nr, ng = ls.entries, ls.start, ls.near, ls.real, ls.near_ghosts
        nl, ref = ls.length, ls.at_build
        z = prm[L.ZERO]
        mc = prm[L.MASS] * prm[L.CW]
        lx = prm[L.DHI] - prm[L.DLO]  # (scalars: a tuple made here cannot enter the prange)
        ly = prm[L.DHI + 1] - prm[L.DLO + 1]
        lz = prm[L.DHI + 2] - prm[L.DLO + 2]
        w0 = kernels.w(T, z, L.block(prm, L.KERNEL))  # i itself
        size, nchunk = ls.chunks[0], ls.chunks[1]
        pkf = pk.reshape(pk.size)  # (a view) for density8_segment
        for colour in range(NC):
            for t in prange(chunk_tasks(nchunk, colour, NC)):
                c = task_chunk(t, colour, NC)
                if 0 <= c < nchunk:
                    if HALF and colour == 0:
                        a, b = written_range(c, NC, size, n)
                        for i in range(np.uint64(a), np.uint64(b)):
                            if CONT:
                                drho[i] = z
                            else:
                                rho[i] = z
                    # unsigned: numba tests a signed index for a negative value on every
                    # access (a dozen per particle here; benchmarks/PERF_LOG.md #31)
                    for i in range(np.uint64(c * size), np.uint64(min(n, (c + 1) * size))):
                        at = (pos[0, i], pos[1, i], pos[2, i] if DIM == 3 else z)
                        lengths = (lx, ly, lz)
                        per = (P0, P1, P2)
                        # nn[i], ng[i]: the entries within h at the last density (after a
                        # build the whole segments: Stepper.search)
                        if V8:
                            acc, m = density8_segment(off[i], nr[i], False, at, (z, z, z), pkf,
                                                      nbr, prm, rho)
                        else:
                            acc, m = density_segment(T, off[i], 0, min(nn[i], nr[i]), nr[i],
                                                     False, SCAT, at, (z, z, z), pos, nbr, prm,
                                                     rho, lengths, DIM, per)
                        nn[i] = m
                        if CONT:
                            vi = (vel[0, i], vel[1, i], vel[2, i] if DIM == 3 else z)
                            dri = continuity_segment(T, off[i], 0, m, False, HALF, NOSLIP, DIFF,
                                                     at, vi, rho[i], (z, z, z), pos, vel, rho,
                                                     nbr, prm, drho, DIM)
                        if MIRROR:
                            m = 0
                            if nl[i] > nr[i]:  # most particles are far from the walls
                                walls = walls_of(ref[0, i], ref[1, i], ref[DIM - 1, i], prm, DIM,
                                                 P0, P1, P2)
                                if V8:
                                    ga, m = density8_segment(off[i] + nr[i], nl[i] - nr[i], True,
                                                             at, walls, pkf, nbr, prm, rho)
                                else:
                                    ga, m = density_segment(T, off[i], nr[i],
                                                            min(nr[i] + ng[i], nl[i]), nl[i],
                                                            True, False, at, walls, pos, nbr,
                                                            prm, rho, lengths, DIM, per)
                                acc += ga
                                if CONT:
                                    dri += continuity_segment(
                                        T, off[i], nr[i], nr[i] + m, True, False, NOSLIP, False,
                                        at, vi, rho[i], walls, pos, vel, rho, nbr, prm, drho,
                                        DIM)
                            ng[i] = m
                        if CONT:
                            if HALF:
                                drho[i] += dri
                            else:
                                drho[i] = dri
                        elif HALF:
                            rho[i] += acc + w0
                        else:
                            rho[i] = acc + w0
                if colour == NC - 1:  # the chunks whose sums are now complete (chunk_tasks)
                    a, b = finished_range(t, NC, size, nchunk, n)
                    for i in range(np.uint64(a), np.uint64(b)):
                        if CONT:  # (all of i's pairs are summed: no row reads rho[i] now)
                            r = rho[i] + drho[i] * dtl
                        else:
                            r = mc * rho[i]
                        rho[i] = r
                        ri = prm[L.ONE] / r
                        term = z
                        if PRESSURE:
                            p = pressure_of(T, r, prm, CLAMP)
                            prs[i] = p
                            term = pressure_terms.term(T, p, ri)
                        pack_row(pk, i, pos[0, i], pos[1, i], pos[2, i] if DIM == 3 else z,
                                 vel, term, ri, r, DIM)

    return density_pass


def build_pressure_pass(ch: L.Choices):
    """The pressure phase alone (the phased step: after a density pass without it): the
    equation of state and the packed rows' pressure term."""
    T = ch.terms
    CLAMP = ch.clamp
    TP, TR, _ = L.pack_slots(ch.dim)

    @pjit
    def pressure_pass(P, n, prm):
        rho, prs, pk = P.density, P.pressure, P.packed
        for i in prange(n):
            p = pressure_of(T, rho[i], prm, CLAMP)
            prs[i] = p
            pk[i, TP] = pressure_terms.term(T, p, pk[i, TR])

    return pressure_pass
