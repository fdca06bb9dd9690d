"""The force phases: the pair accelerations (pressure force, artificial and physical
viscosity) over the neighbour lists, and gravity.

The terms are physics/'s (pressure.py, viscosity.py, the gradients of kernels.py), called by
the names the scene chose (Choices.terms); their sum is the acceleration [m/s^2]. Every pair
term is antisymmetric in i and j (equal masses), so the internal forces conserve momentum
exactly and, without periodic axes, each pair is computed once, by its lower index, and
written to both. Wall ghosts (neighbour entries with S != 0) are j mirrored across the
walls in S, with j's density and pressure and a mirrored velocity (free slip: the normal
components reversed; no slip: the whole velocity reversed). Two particles at the same place
(r = 0) push apart along +-x (by index order), so they never give NaN and the pair force
stays antisymmetric. Gravity is added once a chunk's sums are complete, with the maxima of
|a|^2 and |v|^2 the time step needs.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import layout as L
from . import simd
from .chunks import NCOLOUR, chunk_tasks, finished_range, task_chunk, written_range
from .geometry import min_image, mirror_point, walls_of
from ..jit import inline, jit, pjit
from ..physics import kernels
from ..physics import pressure as pressure_terms
from ..physics import viscosity as viscosity_terms


@jit
def force_segment(T, i, seg, me, walls, rows, prm, lengths, DIM, P0, P1, P2, GHOSTS, SCATTER,
                  NOSLIP, PRESSURE, ARTIFICIAL, VISCOSITY, SAME):
    """The acceleration of particle i from the entries seg = (row, a, b) of its row
    (nbr[row + a:row + b], row = start[i]), the terms chosen by T (Choices.terms) and
    switched on by PRESSURE, ARTIFICIAL and VISCOSITY (SAME: the viscosity's gradient is the
    pressure force's); with SCATTER each pair's term is also subtracted from acc[j] (a pair
    computed once). me = (x, y, z, vx, vy, vz, rho, 1/rho, pressure term) of i; walls: the
    walls its ghosts are mirrored across (GHOSTS: the ghost segment; the only one with
    mirror code); rows = (nbr, pk, acc), pk and acc flat: j's rows start at j PACK and j
    acc_width(DIM), widths known when the pass is compiled (numba's 2D index multiplies by
    the run-time row stride: 3-4 % of the pass); lengths: the periodic lengths, P0-P2 the
    periodic axes. The choices are separate arguments, each a literal at the call site, so
    that numba folds them (fields of a tuple it did not: the pass then computed terms it
    did not use)."""
    lx, ly, lz = lengths
    nbr, pk, acc = rows
    row, a, b = seg
    xi, yi, zi, vxi, vyi, vzi, rhoi, rinvi, ti = me
    wx, wy, wz = walls
    z = prm[L.ZERO]
    m = prm[L.MASS]
    tiny = prm[L.TINY]
    tiny2 = prm[L.TINY2]
    one = prm[L.ONE]
    # each term's numbers, read once per particle (a loop that also stores would reload
    # them for every neighbour: LLVM cannot tell the arrays apart)
    g = L.block(prm, L.GRADIENT)
    kv = L.block(prm, L.VISCOSITY)
    ka = L.block(prm, L.ARTIFICIAL_AT)
    ST, SR, SRHO = L.pack_slots(DIM)
    ax = z
    ay = z
    az = z
    base = np.uint64(row)  # unsigned: no wraparound test per entry (as in the density pass)
    for k in range(np.uint64(a), np.uint64(b)):
        e = nbr[base + k]
        j = np.uint32(e & L.JMASK)  # unsigned: no negative-index wraparound per load
        q = np.uint64(j) * np.uint64(L.PACK)  # j's packed row
        xj = pk[q]
        yj = pk[q + np.uint64(1)]
        zj = pk[q + np.uint64(2)] if DIM == 3 else z
        vxj = pk[q + np.uint64(DIM)]
        vyj = pk[q + np.uint64(DIM + 1)]
        vzj = pk[q + np.uint64(DIM + 2)] if DIM == 3 else z
        if GHOSTS:
            S = e >> L.JBITS
            xj, yj, zj = mirror_point(xj, yj, zj, S, wx, wy, wz, DIM)
            if NOSLIP:  # the whole velocity reversed
                vxj = -vxj
                vyj = -vyj
                vzj = -vzj
            else:  # free slip: the normal components
                vxj, vyj, vzj = mirror_point(vxj, vyj, vzj, S, z, z, z, DIM)
        dx, dy, dz, r2 = min_image(xi - xj, yi - yj, zi - zj, lx, ly, lz, DIM, P0, P1, P2)
        rinvj = pk[q + np.uint64(SR)]
        inv = rinvi * rinvj
        if r2 > tiny2:
            r = np.sqrt(r2)
        else:  # coincident: a tiny separation along x, sign by index
            dx = tiny if i > j else -tiny
            dy = z
            dz = z
            r = abs(dx)
        # the gradient once a pair (the viscosity's too where it is the same one; computed
        # in each term's branch instead, it was not shared and rounded otherwise in places)
        gr = kernels.grad(T, r, g)
        gv = gr if SAME else kernels.viscous_grad(T, r, g)
        tx = z
        ty = z
        tz = z
        if PRESSURE:
            f = pressure_terms.force(T, m, ti, pk[q + np.uint64(ST)], inv, gr)
            tx += f * dx
            ty += f * dy
            tz += f * dz
        if ARTIFICIAL:
            vr = (vxi - vxj) * dx + (vyi - vyj) * dy + (vzi - vzj) * dz
            if vr < z:  # (only between approaching particles)
                f = viscosity_terms.artificial_force(T, m, vr, r, rinvi, rinvj, ka, gr)
                tx += f * dx
                ty += f * dy
                tz += f * dz
        if VISCOSITY:
            # rho_j from the packed row (its 2D slot, or 1 / (1/rho) in 3D)
            rhoj = pk[q + np.uint64(SRHO)] if DIM == 2 else one / rinvj
            rhoi_ = rhoi if DIM == 2 else one / rinvi
            tx, ty, tz = viscosity_terms.add(T, (tx, ty, tz), m, inv, r, (vxi, vyi, vzi),
                                             (vxj, vyj, vzj), rhoi_, rhoj, kv, gv)
        ax += tx
        ay += ty
        az += tz
        if SCATTER:
            u = np.uint64(j) * np.uint64(L.acc_width(DIM))  # j's row
            acc[u] -= tx
            acc[u + np.uint64(1)] -= ty
            if DIM == 3:
                acc[u + np.uint64(2)] -= tz
    return ax, ay, az


@jit
def force8_constants(prm):
    """The numbers the vector force block takes (simd.FORCE8_CONSTANTS), read from prm once
    per segment: its gradient is Wendland C2's (kernels.WendlandC2: ih, one, gw4), its
    viscosity Mueller's (eps, cl), its artificial viscosity Monaghan's."""
    return (prm[L.MASS], prm[L.VISCOSITY], prm[L.H], prm[L.VISCOSITY + 1], prm[L.IH],
            prm[L.ONE], prm[L.GRADIENT + 2], prm[L.TINY], prm[L.TINY2], prm[L.ARTIFICIAL_AT],
            prm[L.ARTIFICIAL_AT + 1], prm[L.ARTIFICIAL_AT + 2])


@inline
def force8_segment(i, base, b, at, vi, rinvi, ti, rows, prm, walls, TERMS):
    """force_segment's entries base .. base + b - 1 of a row in 3D with Wendland C2's
    gradient, eight entries at a time (simd.force8_3d, one call for the whole segment: the
    same terms, summed lane by lane over the blocks, then over the lanes as a fixed tree; pk
    and acc flat, as there). TERMS: simd.force8_terms' literal (the real entries, each pair
    once, or with "free" / "noslip" the wall ghosts across walls = (wx, wy, wz))."""
    z = prm[L.ZERO]
    if b == 0:  # (the intrinsic runs at least one block)
        return z, z, z
    nbr, pk, acc = rows
    return simd.force8_3d(pk, acc, nbr, np.uint64(base), np.uint64(b), i, at[0], at[1], at[2],
                          vi[0], vi[1], vi[2], ti, rinvi, force8_constants(prm), walls, L.JMASK,
                          TERMS)


def vector_terms(ch: L.Choices, pressure: bool, viscosity: bool) -> str | None:
    """The vector block's terms literal (simd.force8_terms) for a force pass of these
    choices, or None where the blocks do not implement them (the scalar loop then):
    3D, each pair once, a pressure force with Wendland C2's gradient, and no viscosity or
    Mueller's."""
    if not (ch.dim == 3 and L.half_pairs(ch) and pressure and ch.gradient == "wendland"):
        return None
    if viscosity and ch.viscosity not in ("none", "mueller"):
        return None
    words = []
    if ch.pressure == "variational":
        words.append("var")
    elif ch.pressure != "sum":
        return None
    if viscosity and ch.viscosity == "mueller":
        words.append("mueller")
    if viscosity and ch.artificial == "monaghan":
        words.append("av")
    return " ".join(words)


def build_force_pass(ch: L.Choices, pressure: bool, viscosity: bool, accumulate: bool,
                     gravity: bool = False, vector: bool = True):
    """A pass over the neighbour lists computing the pressure and/or the viscous (artificial
    and physical) accelerations: the phases pressure_force and viscosity_force (wcsph.py);
    writes (or adds to, if accumulate) acc. With `gravity` (the gravity phase, fused: the
    production step) it also adds gravity and returns (max |a|^2, max |v|^2); otherwise
    zeros.

    Without periodic axes (layout.half_pairs) each pair of real particles is computed
    once, by the lower index, and written to both (chunks.chunk_plan); with periodic axes
    every particle sums over all its neighbours (the wrap-around pairs would make the
    chunks as long as the domain). Wall ghosts are always summed by their particle. The
    real neighbours and the wall ghosts go eight at a time where the vector blocks
    implement the terms (vector_terms; vector=False: the scalar loop, for the tests)."""
    T = ch.terms
    GRAVITY = gravity
    DIM = ch.dim
    P0, P1, P2 = ch.periodic
    MIRROR = ch.mirror
    NOSLIP = ch.noslip
    ON0, ON1, ON2 = (pressure, viscosity and ch.artificial != "none",
                     viscosity and ch.viscosity != "none")
    SAME = ch.gradient != "spiky_paper"  # (the viscosity's gradient: kernels.viscous_gradient_name)
    HALF = L.half_pairs(ch)
    ACCUMULATE = accumulate
    ST, SR, _ = L.pack_slots(DIM)
    NC = NCOLOUR if HALF else 1  # with periodic axes: one colour, no pair written twice
    terms8 = vector_terms(ch, pressure, viscosity) if vector else None
    V8 = terms8 is not None
    REAL8 = terms8 or ""
    GHOST8 = REAL8 + (" noslip" if NOSLIP else " free")

    @pjit
    def force_pass(P, ls, n, prm, tmax):
        """P: state.Particles (its packed rows filled by the density pass: the real
        neighbours closer than h are the first near[i] entries of i's row, the wall ghosts
        its entries real[i]:real[i] + near_ghosts[i]), ls: state.Lists; tmax: scratch for
        the tasks' maxima."""
        pos, vel, pk, acc, rho = P.pos, P.vel, P.packed, P.acc, P.density
        nbr, off, nn, nr, ng, ref = (ls.entries, ls.start, ls.near, ls.real, ls.near_ghosts,
                                     ls.at_build)
        z = prm[L.ZERO]
        lx = prm[L.DHI] - prm[L.DLO]  # (scalars: a tuple made here cannot enter the prange)
        ly = prm[L.DHI + 1] - prm[L.DLO + 1]
        lz = prm[L.DHI + 2] - prm[L.DLO + 2]
        size, nchunk = ls.chunks[0], ls.chunks[1]
        pkf = pk.reshape(pk.size)  # flat views: no copy
        accf = acc.reshape(acc.size)
        for colour in range(NC):
            for t in prange(chunk_tasks(nchunk, colour, NC)):
                c = task_chunk(t, colour, NC)
                if 0 <= c < nchunk:
                    if HALF and not ACCUMULATE and colour == 0:
                        a, b = written_range(c, NC, size, n)
                        for i in range(np.uint64(a), np.uint64(b)):
                            acc[i, 0] = z
                            acc[i, 1] = z
                            if DIM == 3:
                                acc[i, 2] = z
                    # (unsigned: no negative-index test per access; benchmarks/PERF_LOG.md #31)
                    for i in range(np.uint64(c * size), np.uint64(min(n, (c + 1) * size))):
                        at = (pos[0, i], pos[1, i], pos[2, i] if DIM == 3 else z)
                        vi = (vel[0, i], vel[1, i], vel[2, i] if DIM == 3 else z)
                        me = at + vi + (rho[i], pk[i, SR], pk[i, ST])
                        rows = (nbr, pkf, accf)
                        if V8:
                            ax, ay, az = force8_segment(i, off[i], nn[i], at, vi, pk[i, SR],
                                                        pk[i, ST], rows, prm, (z, z, z), REAL8)
                        else:
                            ax, ay, az = force_segment(T, i, (off[i], 0, nn[i]), me, (z, z, z),
                                                       rows, prm, (lx, ly, lz), DIM, P0, P1, P2,
                                                       False, HALF, NOSLIP, ON0, ON1, ON2, SAME)
                        if MIRROR and ng[i] > 0:
                            # the walls chosen at the list build, as the density passes
                            walls = walls_of(ref[0, i], ref[1, i], ref[DIM - 1, i], prm, DIM,
                                             P0, P1, P2)
                            if V8:
                                gx, gy, gz = force8_segment(i, off[i] + nr[i], ng[i], at, vi,
                                                            pk[i, SR], pk[i, ST], rows, prm,
                                                            walls, GHOST8)
                            else:
                                gx, gy, gz = force_segment(T, i, (off[i], nr[i], nr[i] + ng[i]),
                                                           me, walls, rows, prm, (lx, ly, lz),
                                                           DIM, P0, P1, P2, True, False, NOSLIP,
                                                           ON0, ON1, ON2, SAME)
                            ax += gx
                            ay += gy
                            az += gz
                        if ACCUMULATE or HALF:
                            acc[i, 0] += ax
                            acc[i, 1] += ay
                            if DIM == 3:
                                acc[i, 2] += az
                        else:
                            acc[i, 0] = ax
                            acc[i, 1] = ay
                            if DIM == 3:
                                acc[i, 2] = az
                if GRAVITY and colour == NC - 1:  # the chunks now complete (chunks.chunk_tasks)
                    a, b = finished_range(t, NC, size, nchunk, n)
                    tam = z
                    tvm = z
                    for i in range(np.uint64(a), np.uint64(b)):
                        a2, v2 = add_gravity(acc, vel, i, prm, DIM)
                        tam = max(tam, a2)
                        tvm = max(tvm, v2)
                    tmax[t, 0] = tam
                    tmax[t, 1] = tvm
        amax = z
        vmax = z
        if GRAVITY:  # the tasks' maxima (exact, in any order)
            for t in range(chunk_tasks(nchunk, NC - 1, NC)):
                amax = max(amax, tmax[t, 0])
                vmax = max(vmax, tmax[t, 1])
        return amax, vmax

    return force_pass


@jit
def add_gravity(acc, vel, i, prm, dim):
    """acc[i] += g; returns (|a_i|^2, |v_i|^2) for the time-step limits (the production
    force pass and the phased step's gravity pass)."""
    ax = acc[i, 0] + prm[L.G]
    ay = acc[i, 1] + prm[L.G + 1]
    acc[i, 0] = ax
    acc[i, 1] = ay
    a2 = ax * ax + ay * ay
    v2 = vel[0, i] * vel[0, i] + vel[1, i] * vel[1, i]
    if dim == 3:
        az = acc[i, 2] + prm[L.G + 2]
        acc[i, 2] = az
        a2 += az * az
        v2 += vel[2, i] * vel[2, i]
    return a2, v2


@pjit
def gravity_pass(P, n, prm):
    """The gravity phase alone: add g; return (max |a|^2, max |v|^2) for the time step."""
    acc, vel = P.acc, P.vel
    amax = prm[L.ZERO]
    vmax = prm[L.ZERO]
    for i in prange(n):
        a2, v2 = add_gravity(acc, vel, i, prm, vel.shape[0])
        amax = max(amax, a2)
        vmax = max(vmax, v2)
    return amax, vmax
