"""Symplectic Euler (the paper's eqs. 7-8), walls, obstacles and the stability watch.

v(t+dt) = v(t) + a dt;  x(t+dt) = x(t) + v(t+dt) dt.
Walls: a particle past a wall is put back just inside (1e-3 spacing) and its
normal velocity is reversed and scaled by the restitution (the paper's
reflection with damping); with mirror walls this is only a safety net.
Periodic axes wrap. Obstacles (boxes) push a particle out through the nearest
face and reflect the same way.
Watch codes per particle: 0 fine, 1 non-finite position or velocity,
2 faster than watch.max_speed sound speeds, 3 density above
watch.max_density_ratio rest densities.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import layout as L
from .jit import jit, pjit

WATCH_CAUSES = {1: "non-finite position or velocity", 2: "speed above the limit",
                3: "density above the limit"}


@jit
def displacement(pos, ref, i, a, prm, PER, MIRROR, near):
    """Particle i's displacement along axis a since the list build (the minimum image
    on a periodic axis), and the interval it adds to the bounding box: [d, d], or
    [-|d|, |d|] (d and its mirror image) with mirror walls when the particle was
    within `near` of a wall on this axis at the build."""
    d = pos[a, i] - ref[a, i]
    if PER:
        span = prm[L.DHI + a] - prm[L.DLO + a]
        d -= span * np.rint(d / span)
        return d, d, d
    if MIRROR:  # selects, not branches: a branch here made the pass 7x slower
        m = abs(d)
        w = (ref[a, i] - prm[L.DLO + a] < near) | (prm[L.DHI + a] - ref[a, i] < near)
        return d, -m if w else d, m if w else d
    return d, d, d


def build_update_pass(ch: L.Choices):
    DIM = ch.dim
    PER = ch.periodic
    OBST = ch.obstacles
    MIRROR = ch.mirror

    @pjit
    def update_pass(pos, vel, acc, rho, n, dt, prm, obst, flags, ref):
        """Advance, apply walls and obstacles, flag bad particles. Returns how many, the
        largest squared displacement since the last neighbour-list build (from ref; the
        minimum image on periodic axes), and the per-axis bounding box of the
        displacements (lo x, y, z, hi x, y, z), which holds each displacement mirrored
        across a wall too for the particles within 2 list cutoffs of it (the sources of
        wall ghosts): Stepper.update's two tests of the list."""
        rest = prm[L.REST]
        z = prm[L.ZERO]
        dmax = z
        lo0 = prm[L.INF]  # the bounding box starts empty
        lo1 = prm[L.INF]
        lo2 = prm[L.INF]
        hi0 = -prm[L.INF]
        hi1 = -prm[L.INF]
        hi2 = -prm[L.INF]
        near = prm[L.HC] + prm[L.HC]
        delta = prm[L.DELTA]
        vmax2 = prm[L.VMAX2]
        rhomax = prm[L.RHOMAX]
        nbad = 0
        for i in prange(n):
            v2 = prm[L.ZERO]
            ok = True
            for a in range(DIM):
                v = vel[a, i] + acc[a, i] * dt
                x = pos[a, i] + v * dt
                lo = prm[L.DLO + a]
                hi = prm[L.DHI + a]
                if PER[a]:
                    if x < lo or x >= hi:
                        x = lo + (x - lo) - (hi - lo) * np.floor((x - lo) / (hi - lo))
                        if x >= hi:  # rounding at the top edge
                            x = lo
                else:
                    if x < lo + delta:
                        x = lo + delta
                        if v < 0:
                            v = -rest * v
                    elif x > hi - delta:
                        x = hi - delta
                        if v > 0:
                            v = -rest * v
                if not (np.isfinite(x) and np.isfinite(v)):
                    ok = False
                pos[a, i] = x
                vel[a, i] = v
                v2 += v * v
            if OBST:
                for b in range(obst.shape[0]):
                    inside = True
                    for a in range(DIM):
                        if not (obst[b, 0, a] < pos[a, i] < obst[b, 1, a]):
                            inside = False
                    if inside:
                        best = np.inf
                        ba = 0
                        bs = 0
                        for a in range(DIM):  # nearest face that opens into the domain
                            dlo = pos[a, i] - obst[b, 0, a]
                            dhi = obst[b, 1, a] - pos[a, i]
                            if dlo < best and (PER[a] or obst[b, 0, a] - delta > prm[L.DLO + a]):
                                best, ba, bs = dlo, a, 0
                            if dhi < best and (PER[a] or obst[b, 1, a] + delta < prm[L.DHI + a]):
                                best, ba, bs = dhi, a, 1
                        if best == np.inf:
                            pass  # the obstacle fills the domain across: nothing to do
                        elif bs == 0:
                            pos[ba, i] = obst[b, 0, ba] - delta
                            if vel[ba, i] > 0:
                                vel[ba, i] = -rest * vel[ba, i]
                        else:
                            pos[ba, i] = obst[b, 1, ba] + delta
                            if vel[ba, i] < 0:
                                vel[ba, i] = -rest * vel[ba, i]
            d0, l0, h0 = displacement(pos, ref, i, 0, prm, PER[0], MIRROR, near)
            d1, l1, h1 = displacement(pos, ref, i, 1, prm, PER[1], MIRROR, near)
            d2, l2, h2 = z, z, z
            if DIM == 3:
                d2, l2, h2 = displacement(pos, ref, i, 2, prm, PER[2], MIRROR, near)
            lo0 = min(lo0, l0)
            hi0 = max(hi0, h0)
            lo1 = min(lo1, l1)
            hi1 = max(hi1, h1)
            lo2 = min(lo2, l2)
            hi2 = max(hi2, h2)
            r2 = d0 * d0 + d1 * d1 + d2 * d2
            if not (r2 == r2):  # a NaN position counts as moved (the watch stops the run)
                r2 = prm[L.INF]
            dmax = max(dmax, r2)
            code = 0
            if not ok:
                code = 1
            elif v2 > vmax2:
                code = 2
            elif rho[i] > rhomax:
                code = 3
            flags[i] = code
            if code != 0:
                nbad += 1
        return nbad, dmax, lo0, lo1, lo2, hi0, hi1, hi2

    return update_pass
