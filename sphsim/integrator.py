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
from .jit import pjit

WATCH_CAUSES = {1: "non-finite position or velocity", 2: "speed above the limit",
                3: "density above the limit"}


def build_update_pass(ch: L.Choices):
    DIM = ch.dim
    PER = ch.periodic
    OBST = ch.obstacles

    @pjit
    def update_pass(pos, vel, acc, rho, n, dt, prm, obst, flags, ref):
        """Advance, apply walls and obstacles, flag bad particles; return how many, and
        the largest squared distance a particle now lies from its place at the last
        neighbour-list build (ref; the minimum image on periodic axes)."""
        rest = prm[L.REST]
        dmax = prm[L.ZERO]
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
            d2 = prm[L.ZERO]
            for a in range(DIM):
                d = pos[a, i] - ref[a, i]
                if PER[a]:
                    span = prm[L.DHI + a] - prm[L.DLO + a]
                    d -= span * np.rint(d / span)
                d2 += d * d
            if not (d2 == d2):  # a NaN position counts as moved (the watch stops the run)
                d2 = prm[L.INF]
            dmax = max(dmax, d2)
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
        return nbad, dmax

    return update_pass
