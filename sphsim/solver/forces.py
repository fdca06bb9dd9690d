"""Pressure force, viscosity force, external force.

Accelerations (force per unit mass, m/s^2), after the paper (Mueller 2003):
- pressure:  a_i = -sum_j m (p_i + p_j) / (rho_i rho_j) grad W_ij
  (symmetric in i, j, so internal forces conserve momentum exactly). The paper's
  eq. 13 (Mueller 2003) divides by 2 rho_j: in the interior sum_j m p_i / rho_j
  grad W_ij vanishes, so that form is half of -grad p / rho and a resting column
  needs twice the hydrostatic pressure; without the 2 it is -grad p / rho
  (docs/validation.md, hydrostatic tank).
- viscosity 'mueller', eq. 18:  a_i = eps sum_j m (v_j - v_i) / (rho_i rho_j) lap W_ij
- viscosity 'morris' (Morris et al. 1997, with mu = rho nu):
  a_i = sum_j m nu (rho_i + rho_j) / (rho_i rho_j) (r_ij . grad_i W_ij) / (r_ij^2 + 0.01 h^2) v_ij
  with the pressure force's gradient (spiky for 'spiky_paper', which is not a gradient) and
  nu divided by this sum's value on the resting lattice (kernels.morris_lattice_factor), so
  the term is nu lap(v) there
- gravity, added in the external pass, which also returns max |a|^2 and max |v|^2
  for the time-step limits.
Wall ghosts (neighbour entries with S != 0) are j mirrored across the walls in
S, with j's density and pressure and a mirrored velocity (free slip: the normal
components reversed; no slip: the whole velocity reversed).
Two particles at the same place (r = 0) push apart along +-x (by index order),
so they never give NaN and the pair force stays antisymmetric.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import layout as L
from .grid import (NCOLOUR, chunk_tasks, finished_range, min_image, mirror_point, task_chunk,
                   walls_of, written_range)
from ..jit import inline, jit, pjit
from ..physics.kernels import lap_visc
from . import simd
from .simd import ACC_SLOTS, PACK


PACK_WIDTH = PACK  # x, y, (z,) vx, vy, (vz,) p, 1/rho, rho: 8 in 3D (one 32-byte row in float32)


def acc_width(dim: int) -> int:
    """Slots of an acceleration row: in 3D four (the vector force block, simd.force8_3d,
    adds a row as one 4-slot load and store; the 4th slot stays 0), in 2D two."""
    return ACC_SLOTS if dim == 3 else dim


@jit
def grad_constants(prm):
    """The numbers grad_over_r needs, read from prm once per particle: a loop that also
    stores (the half-pair pass writes to its neighbours) would otherwise reload them
    for every neighbour, since LLVM cannot tell the arrays apart."""
    return (prm[L.IH], prm[L.ONE], prm[L.GW4], prm[L.H2], prm[L.ZERO], prm[L.GP6],
            prm[L.H16], prm[L.P08], prm[L.G64], prm[L.P03], prm[L.H], prm[L.CG])


@jit
def grad_over_r(r, kc, kind):
    """|grad W| / r of the pressure-gradient kernel (the formulas of kernels.g_*):
    kind 0 spiky, 1 the paper's eq. 15, 2 the gradient of poly6, 3 of paper16, 4 of
    Wendland C2 (kernel.gradient = "density"); without a division where the kernel
    allows (Wendland C2 20 C (1 - q)^3 / h^2, poly6 6 C (h^2 - r^2)^2). kc:
    grad_constants, in the solver's precision (a Python literal would make a float32
    pass compute in float64)."""
    if kind == 4:
        q = min(r * kc[0], kc[1])
        d = kc[1] - q
        return kc[2] * d * d * d
    if kind == 2:
        d = max(kc[3] - r * r, kc[4])
        return kc[5] * d * d
    if kind == 3:
        r2 = r * r
        d = kc[6] - r2 ** kc[7]
        return kc[8] * r2 ** kc[9] * d * d * d / r
    d = kc[10] - r
    if kind == 1:
        return kc[11] * d * d * d / r
    return kc[11] * d * d / r


@jit
def force_segment(i, base, a, b, GHOSTS, SCATTER, xi, yi, zi, vxi, vyi, vzi, rhoi, rinvi, pi,
                  wx, wy, wz, nbr, pk, prm, acc, lx, ly, lz, DIM, P0, P1, P2, NOSLIP, PRESSURE,
                  VARIATIONAL, ARTIFICIAL, MUELLER, MORRIS, GRADK, MORRISK):
    """The acceleration of particle i from the entries a:b of its row (nbr[base:], base =
    off[i]); with SCATTER each pair's term is also subtracted from acc[j] (every term is
    antisymmetric in i, j, so a pair is computed once). pi: i's pressure term, as in its
    packed row (grid.pack_row: p / rho^2 with VARIATIONAL, else p). Mirror code only in the ghost
    segment (GHOSTS; like the other choices, a constant at each call site). pk and acc
    are the flat views of the packed rows and the acceleration rows: j's row starts at
    j PACK_WIDTH and j acc_width(DIM), widths known when the pass is compiled (numba's
    2D index multiplies by the run-time row stride: 3-4 % of the pass)."""
    z = prm[L.ZERO]
    h = prm[L.H]
    m = prm[L.MASS]
    eps = prm[L.EPS]
    nu = prm[L.NU]
    eta2 = prm[L.ETA2]
    tiny = prm[L.TINY]
    tiny2 = prm[L.TINY2]
    cl = prm[L.CL]
    one = prm[L.ONE]
    ava = prm[L.AVA]
    avb = prm[L.AVB]
    aveta2 = prm[L.AVETA2]
    kc = grad_constants(prm)
    SP, SRINV, SRHO = 2 * DIM, 2 * DIM + 1, 2 * DIM + 2  # slots of pk (grid.pack_row)
    ax = z
    ay = z
    az = z
    row = np.uint64(base)  # unsigned: no wraparound test per entry (as in density_segment)
    for k in range(np.uint64(a), np.uint64(b)):
        e = nbr[row + k]
        j = np.uint32(e & L.JMASK)  # unsigned: no negative-index wraparound per load
        q = np.uint64(j) * np.uint64(PACK_WIDTH)  # j's packed row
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
        inv = rinvi * pk[q + np.uint64(SRINV)]
        if r2 > tiny2:
            r = np.sqrt(r2)
        else:  # coincident: a tiny separation along x, sign by index
            dx = tiny if i > j else -tiny
            dy = z
            dz = z
            r = abs(dx)
        tx = z
        ty = z
        tz = z
        if PRESSURE:
            # pi and pk's slot: p / rho^2 (variational), or p (then over rho_i rho_j)
            if VARIATIONAL:
                f = m * (pi + pk[q + np.uint64(SP)]) * grad_over_r(r, kc, GRADK)
            else:
                f = m * (pi + pk[q + np.uint64(SP)]) * inv * grad_over_r(r, kc, GRADK)
            tx += f * dx
            ty += f * dy
            tz += f * dz
        if ARTIFICIAL:  # Monaghan 1992, between approaching particles only
            vr = (vxi - vxj) * dx + (vyi - vyj) * dy + (vzi - vzj) * dz
            if vr < z:
                mu = vr / (r * r + aveta2)
                f = m * (avb * mu - ava) * mu * (rinvi + pk[q + np.uint64(SRINV)]) * grad_over_r(
                    r, kc, GRADK)
                tx += f * dx
                ty += f * dy
                tz += f * dz
        if MUELLER:
            f = eps * m * inv * lap_visc(r, h, cl)
            tx += f * (vxj - vxi)
            ty += f * (vyj - vyi)
            tz += f * (vzj - vzi)
        if MORRIS:
            if DIM == 2:
                rsum = rhoi + pk[q + np.uint64(SRHO)]
            else:
                rsum = one / rinvi + one / pk[q + np.uint64(SRINV)]
            f = m * nu * rsum * inv * grad_over_r(r, kc, MORRISK) * (r * r) / (r * r + eta2)
            tx -= f * (vxi - vxj)
            ty -= f * (vyi - vyj)
            tz -= f * (vzi - vzj)
        ax += tx
        ay += ty
        az += tz
        if SCATTER:
            u = np.uint64(j) * np.uint64(ACC_SLOTS if DIM == 3 else DIM)  # j's row (acc_width)
            acc[u] -= tx
            acc[u + np.uint64(1)] -= ty
            if DIM == 3:
                acc[u + np.uint64(2)] -= tz
    return ax, ay, az


@jit
def force8_constants(prm):
    """The numbers the vector force block takes (simd.FORCE8_CONSTANTS), read from prm once
    per segment."""
    return (prm[L.MASS], prm[L.EPS], prm[L.H], prm[L.CL], prm[L.IH], prm[L.ONE], prm[L.GW4],
            prm[L.TINY], prm[L.TINY2], prm[L.AVA], prm[L.AVB], prm[L.AVETA2])


@inline
def force8_segment(i, base, b, xi, yi, zi, vxi, vyi, vzi, rinvi, pi, nbr, pk, acc, prm, walls,
                   TERMS):
    """force_segment's entries base .. base + b - 1 of a row in 3D with Wendland C2's
    gradient, eight entries at a time (simd.force8_3d, one call for the whole segment: the
    same terms, summed lane by lane over the blocks, then over the lanes as a fixed tree; pk
    and acc flat, as there). TERMS: simd.force8_terms' literal (the real entries, each pair
    once, or with "free" / "noslip" the wall ghosts across walls = (wx, wy, wz))."""
    z = prm[L.ZERO]
    if b == 0:  # (the intrinsic runs at least one block)
        return z, z, z
    return simd.force8_3d(pk, acc, nbr, np.uint64(base), np.uint64(b), i, xi, yi, zi, vxi, vyi,
                          vzi, pi, rinvi, force8_constants(prm), walls, L.JMASK, TERMS)


def build_force_pass(ch: L.Choices, pressure: bool, viscosity: bool, accumulate: bool,
                     external: bool = False, vector: bool = True):
    """A pass over the neighbour list computing the pressure and/or viscosity
    acceleration; writes (or adds to, if accumulate) acc. With `external` it
    also adds gravity and returns (max |a|^2, max |v|^2) (the production step
    fuses everything into this one pass); otherwise it returns zeros.

    Without periodic axes (layout.half_pairs) each pair of real particles is computed
    once, by the lower index, and written to both (grid.chunk_plan); with periodic axes
    every particle sums over all its neighbours (the wrap-around pairs would make the
    chunks as long as the domain). Wall ghosts are always summed by their particle."""
    EXTERNAL = external
    DIM = ch.dim
    P0, P1, P2 = ch.periodic
    MIRROR = ch.mirror
    NOSLIP = ch.noslip
    PRESSURE = pressure
    MUELLER = viscosity and ch.visc == L.VISC_MUELLER
    MORRIS = viscosity and ch.visc == L.VISC_MORRIS
    HALF = L.half_pairs(ch)
    # 0 spiky, 1 spiky_paper, 2/3/4 the gradient of the density kernel (poly6/paper16/wendland)
    GRADK = ch.gradient_kernel if ch.gradient_kernel < 2 else 2 + ch.density_kernel
    MORRISK = 0 if GRADK == 1 else GRADK  # Morris needs a true gradient: spiky for spiky_paper
    SP, SRINV = 2 * DIM, 2 * DIM + 1  # the pressure and 1 / rho slots of pk (grid.pack_row)
    VARIATIONAL = ch.variational
    NC = NCOLOUR if HALF else 1  # with periodic axes: one colour, no pair written twice
    # the real neighbours (each pair once) and the wall ghosts eight at a time
    # (simd.force8_3d*): 3D, Wendland C2's gradient, pressure with or without Mueller's
    # viscosity (vector=False: the scalar loop for them too, for the tests)
    V8 = vector and DIM == 3 and HALF and PRESSURE and GRADK == 4 and not MORRIS
    ARTIFICIAL = viscosity and ch.artificial
    # the vector blocks' terms (simd.force8_terms), literals fixed here
    REAL8 = " ".join(w for w, on in (("var", VARIATIONAL), ("mueller", MUELLER),
                                      ("av", ARTIFICIAL)) if on)
    GHOST8 = REAL8 + (" noslip" if NOSLIP else " free")

    @pjit
    def force_pass(pos, vel, rho, prs, pk, n, nbr, off, nn, nr, ng, prm, acc, ref, plan, tmax):
        """pk: the packed particle rows (grid.pack_row), one cache line per neighbour. The
        real neighbours closer than h are the first nn[i] entries of i's row (nbr[off[i]:]),
        the wall ghosts its entries nr[i]:nr[i] + ng[i] (layout.py,
        grid.build_list_density_pass); plan: grid.chunk_plan's."""
        z = prm[L.ZERO]
        lx = prm[L.DHI] - prm[L.DLO]
        ly = prm[L.DHI + 1] - prm[L.DLO + 1]
        lz = prm[L.DHI + 2] - prm[L.DLO + 2]
        size, nchunk = plan[0], plan[1]
        pkf = pk.reshape(pk.size)  # flat views for force_segment (views: no copy)
        accf = acc.reshape(acc.size)
        for colour in range(NC):
            for t in prange(chunk_tasks(nchunk, colour, NC)):
                c = task_chunk(t, colour, NC)
                if 0 <= c < nchunk:
                    if HALF and not accumulate and colour == 0:
                        a, b = written_range(c, NC, size, n)
                        for i in range(np.uint64(a), np.uint64(b)):
                            acc[i, 0] = z
                            acc[i, 1] = z
                            if DIM == 3:
                                acc[i, 2] = z
                    # (unsigned: no negative-index test per access; benchmarks/PERF_LOG.md #31)
                    for i in range(np.uint64(c * size), np.uint64(min(n, (c + 1) * size))):
                        xi = pos[0, i]
                        yi = pos[1, i]
                        zi = pos[2, i] if DIM == 3 else z
                        vxi = vel[0, i]
                        vyi = vel[1, i]
                        vzi = vel[2, i] if DIM == 3 else z
                        if V8:
                            ax, ay, az = force8_segment(i, off[i], nn[i], xi, yi, zi, vxi, vyi,
                                                        vzi, pk[i, SRINV], pk[i, SP], nbr, pkf,
                                                        accf, prm, (z, z, z), REAL8)
                        else:
                            ax, ay, az = force_segment(i, off[i], 0, nn[i], False, HALF, xi, yi,
                                                       zi, vxi, vyi, vzi, rho[i], pk[i, SRINV],
                                                       pk[i, SP], z, z, z, nbr, pkf, prm, accf, lx,
                                                       ly, lz, DIM, P0, P1, P2, NOSLIP, PRESSURE,
                                                       VARIATIONAL, ARTIFICIAL, MUELLER, MORRIS,
                                                       GRADK, MORRISK)
                        if MIRROR and ng[i] > 0:
                            # the walls chosen at the list build, as the density passes
                            wx, wy, wz = walls_of(ref[0, i], ref[1, i], ref[DIM - 1, i], prm,
                                                  DIM, P0, P1, P2)
                            if V8:
                                gx, gy, gz = force8_segment(i, off[i] + nr[i], ng[i], xi, yi,
                                                            zi, vxi, vyi, vzi, pk[i, SRINV],
                                                            pk[i, SP], nbr, pkf, accf, prm,
                                                            (wx, wy, wz), GHOST8)
                            else:
                                gx, gy, gz = force_segment(i, off[i], nr[i], nr[i] + ng[i], True,
                                                           False, xi, yi, zi, vxi, vyi, vzi,
                                                           rho[i], pk[i, SRINV], pk[i, SP], wx,
                                                           wy, wz, nbr, pkf, prm, accf, lx, ly,
                                                           lz, DIM, P0, P1, P2, NOSLIP, PRESSURE,
                                                           VARIATIONAL, ARTIFICIAL, MUELLER,
                                                           MORRIS, GRADK, MORRISK)
                            ax += gx
                            ay += gy
                            az += gz
                        if accumulate or HALF:
                            acc[i, 0] += ax
                            acc[i, 1] += ay
                            if DIM == 3:
                                acc[i, 2] += az
                        else:
                            acc[i, 0] = ax
                            acc[i, 1] = ay
                            if DIM == 3:
                                acc[i, 2] = az
                if EXTERNAL and colour == NC - 1:  # the chunks now complete (grid.chunk_tasks)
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
        if EXTERNAL:  # the tasks' maxima (exact, in any order)
            for t in range(chunk_tasks(nchunk, NC - 1, NC)):
                amax = max(amax, tmax[t, 0])
                vmax = max(vmax, tmax[t, 1])
        return amax, vmax

    return force_pass


def build_pack_pressure(ch: L.Choices):
    """The pressure slot of the packed rows (grid.pack_row: p / rho^2 with
    forces.pressure = "variational", else p), for the phased step, whose density pass
    runs before the equation of state."""
    DIM = ch.dim
    VARIATIONAL = ch.variational

    @pjit
    def pack_pressure(prs, n, pk):
        for i in prange(n):
            if VARIATIONAL:
                ri = pk[i, 2 * DIM + 1]  # 1 / rho
                pk[i, 2 * DIM] = prs[i] * ri * ri
            else:
                pk[i, 2 * DIM] = prs[i]

    return pack_pressure


@jit
def add_gravity(acc, vel, i, prm, dim):
    """acc[i] += g; returns (|a_i|^2, |v_i|^2) for the time-step limits (the production
    force pass and the phased step's external_pass)."""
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
def external_pass(acc, vel, n, prm):
    """Add gravity; return (max |a|^2, max |v|^2) for the time-step limits."""
    amax = prm[L.ZERO]
    vmax = prm[L.ZERO]
    for i in prange(n):
        a2, v2 = add_gravity(acc, vel, i, prm, vel.shape[0])
        amax = max(amax, a2)
        vmax = max(vmax, v2)
    return amax, vmax
