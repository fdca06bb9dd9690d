"""The update, walls and watch phases: symplectic Euler (the paper's eqs. 7-8), walls,
obstacles, and the stability watch.

- update: v(t+dt) = v(t) + a dt;  x(t+dt) = x(t) + v(t+dt) dt.
- walls: a particle past a wall is put back just inside (1e-3 spacing) and its normal
  velocity is reversed and scaled by the restitution (the paper's reflection with damping);
  with mirror walls this is only a safety net. Periodic axes wrap. Obstacles (boxes) push a
  particle out through the nearest face and reflect the same way. Also what the lists'
  staleness test needs: each particle's displacement since the last list build.
- watch: per particle 0 fine, 1 non-finite position or velocity, 2 faster than
  watch.max_speed sound speeds, 3 density above watch.max_density_ratio rest densities.

Each phase is a function of one particle's values (kick_drift, wall, obstacles,
displacement, watch_code); the production step runs the three in one pass over the
particles (build_update_pass), the phased step one pass each (build_phase_passes).
"""

from __future__ import annotations

import numpy as np
from numba import prange

from . import layout as L
from .grid import NCHUNK
from ..jit import inline, pjit

WATCH_CAUSES = {1: "non-finite position or velocity", 2: "speed above the limit",
                3: "density above the limit", 4: "most compressed where a pressure solve did not "
                "converge"}
UNCONVERGED = 4  # (set by the scheme after the pass: dfsph.update)


@inline
def kick_drift(x, v, a, dt):
    """Symplectic Euler on one axis: the velocity first, then the position with it."""
    v = v + a * dt
    return x + v * dt, v


@inline
def wall(x, v, lo, hi, rest, delta, PERIODIC):
    """One axis's walls: wrap on a periodic axis; else put a particle past a wall back inside
    it (delta) and reflect its velocity with the restitution."""
    if PERIODIC:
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
    return x, v


@inline
def obstacles(pos, vel, i, obst, lows, highs, rest, delta, DIM, PER):
    """Push particle i out of every obstacle (box) it is in, through the nearest face that
    opens into the domain, reflecting its velocity there."""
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
                if dlo < best and (PER[a] or obst[b, 0, a] - delta > lows[a]):
                    best, ba, bs = dlo, a, 0
                if dhi < best and (PER[a] or obst[b, 1, a] + delta < highs[a]):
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


@inline
def displacement(x, ref, lo, hi, near, PERIODIC, MIRROR):
    """One axis's displacement since the list build d (the minimum image on a periodic axis)
    and the interval it adds to the displacements' box: [d, d], or [-|d|, |d|] (d and its
    mirror image) with mirror walls for a particle within 2 cutoffs (`near`) of a wall on
    this axis at the build; selects, not branches (a branch made the pass several times
    slower). Returns (d, box low, box high)."""
    d = x - ref
    dl = d
    dh = d
    if PERIODIC:
        span = hi - lo
        d -= span * np.rint(d / span)
        dl = d
        dh = d
    elif MIRROR:
        m = abs(d)
        w = (ref - lo < near) | (hi - ref < near)
        dl = -m if w else d
        dh = m if w else d
    return d, dl, dh


@inline
def watch_code(ok, v2, rho, vmax2, rhomax):
    """The watch's code of one particle (WATCH_CAUSES; 0 fine)."""
    if not ok:
        return 1
    if v2 > vmax2:
        return 2
    if rho > rhomax:
        return 3
    return 0


def build_update_pass(ch: L.Choices, kick: bool = True):
    """The update, walls and watch phases in one pass over the particles (the production
    step). kick=False: x += v dt only (a scheme whose solve made the velocity: dfsph.py)."""
    KICK = kick
    DIM = ch.dim
    PER = ch.periodic
    P0, P1, P2 = PER
    OBST = ch.obstacles
    MIRROR = ch.mirror
    PKPOS = L.vector_density(ch)  # the packed rows' position slots follow pos

    @pjit
    def update_pass(P, ref, n, dt, prm, obst, part):
        """Advance, apply walls and obstacles, flag bad particles. Returns how many, the
        largest squared displacement since the last neighbour-list build (from ref, the
        lists' at_build; the minimum image on periodic axes), and the per-axis bounding box
        of the displacements (lo x, y, z, hi x, y, z), which holds each displacement
        mirrored across a wall too for the particles within 2 list cutoffs of it (the
        sources of wall ghosts): Stepper.update's two tests of the list. The particles go in
        NCHUNK fixed chunks, each reducing into its row of the scratch `part` (NCHUNK, 8),
        so the result does not depend on the thread count (and numba's reduction code,
        slow to compile for eight variables, is not needed). With layout.vector_density the
        new positions are also written to the packed rows' first slots, where the list
        density reads them."""
        pos, vel, acc, rho, flags, pk = P.pos, P.vel, P.acc, P.density, P.flags, P.packed
        rest = prm[L.REST]
        z = prm[L.ZERO]
        inf = prm[L.INF]
        delta = prm[L.DELTA]
        vmax2 = prm[L.VMAX2]
        rhomax = prm[L.RHOMAX]
        near = prm[L.HC] + prm[L.HC]
        # the domain's bounds, read once (in the loop every store to pos or vel would
        # make LLVM reload them: it cannot tell the arrays apart)
        lows = (prm[L.DLO], prm[L.DLO + 1], prm[L.DLO + 2])
        highs = (prm[L.DHI], prm[L.DHI + 1], prm[L.DHI + 2])
        size = (n + NCHUNK - 1) // NCHUNK
        for c in prange(NCHUNK):
            dmax = z
            nbad = 0
            lo0 = inf  # the box starts empty
            lo1 = inf
            lo2 = inf
            hi0 = -inf
            hi1 = -inf
            hi2 = -inf
            # an unsigned index: no test for a negative index on each of the ~20 array
            # accesses per particle (benchmarks/PERF_LOG.md #31)
            for i in range(np.uint64(c * size), np.uint64(min(n, (c + 1) * size))):
                v2 = z
                ok = True
                for a in range(DIM):
                    if KICK:
                        x, v = kick_drift(pos[a, i], vel[a, i], acc[i, a], dt)
                    else:
                        v = vel[a, i]
                        x = pos[a, i] + v * dt
                    x, v = wall(x, v, lows[a], highs[a], rest, delta, PER[a])
                    if not (np.isfinite(x) and np.isfinite(v)):
                        ok = False
                    pos[a, i] = x
                    vel[a, i] = v
                    v2 += v * v
                if OBST:
                    obstacles(pos, vel, i, obst, lows, highs, rest, delta, DIM, (P0, P1, P2))
                if PKPOS:
                    for a in range(DIM):
                        pk[i, a] = pos[a, i]
                r2 = z
                for a in range(DIM):
                    d, dl, dh = displacement(pos[a, i], ref[a, i], lows[a], highs[a], near,
                                             PER[a], MIRROR)
                    if a == 0:  # (the loop over a is unrolled: these tests fold away)
                        lo0 = min(lo0, dl)
                        hi0 = max(hi0, dh)
                    elif a == 1:
                        lo1 = min(lo1, dl)
                        hi1 = max(hi1, dh)
                    else:
                        lo2 = min(lo2, dl)
                        hi2 = max(hi2, dh)
                    r2 += d * d
                if not (r2 == r2):  # a NaN position counts as moved (the watch stops the run)
                    r2 = inf
                dmax = max(dmax, r2)
                code = watch_code(ok, v2, rho[i], vmax2, rhomax)
                flags[i] = code
                if code != 0:
                    nbad += 1
            part[c, 0] = nbad
            part[c, 1] = dmax
            part[c, 2] = lo0
            part[c, 3] = lo1
            part[c, 4] = lo2
            part[c, 5] = hi0
            part[c, 6] = hi1
            part[c, 7] = hi2
        return reduce_parts(part, z, inf)

    return update_pass


@inline
def reduce_parts(part, z, inf):
    """The chunks' results of update_pass (or of the walls and watch passes) combined, in a
    fixed order: exact."""
    nbad = 0
    dmax = z
    lo0 = inf
    lo1 = inf
    lo2 = inf
    hi0 = -inf
    hi1 = -inf
    hi2 = -inf
    for c in range(NCHUNK):
        nbad += int(part[c, 0])
        dmax = max(dmax, part[c, 1])
        lo0 = min(lo0, part[c, 2])
        lo1 = min(lo1, part[c, 3])
        lo2 = min(lo2, part[c, 4])
        hi0 = max(hi0, part[c, 5])
        hi1 = max(hi1, part[c, 6])
        hi2 = max(hi2, part[c, 7])
    return nbad, dmax, lo0, lo1, lo2, hi0, hi1, hi2


def build_phase_passes(ch: L.Choices):
    """The update, walls and watch phases as three passes (the phased step, for `sphsim
    bench`'s breakdown): the same functions of each particle's values as the production
    pass, run one phase at a time; together they return update_pass's result."""
    DIM = ch.dim
    PER = ch.periodic
    P0, P1, P2 = PER
    OBST = ch.obstacles
    MIRROR = ch.mirror
    PKPOS = L.vector_density(ch)

    @pjit
    def kick_drift_pass(P, n, dt):
        pos, vel, acc = P.pos, P.vel, P.acc
        for i in prange(n):
            for a in range(DIM):
                x, v = kick_drift(pos[a, i], vel[a, i], acc[i, a], dt)
                pos[a, i] = x
                vel[a, i] = v

    @pjit
    def walls_pass(P, ref, n, prm, obst, part):
        """Walls, obstacles, and the displacements since the list build (into part: rows
        1 and 2-7 of update_pass's)."""
        pos, vel, pk = P.pos, P.vel, P.packed
        rest = prm[L.REST]
        z = prm[L.ZERO]
        inf = prm[L.INF]
        delta = prm[L.DELTA]
        near = prm[L.HC] + prm[L.HC]
        lows = (prm[L.DLO], prm[L.DLO + 1], prm[L.DLO + 2])
        highs = (prm[L.DHI], prm[L.DHI + 1], prm[L.DHI + 2])
        size = (n + NCHUNK - 1) // NCHUNK
        for c in prange(NCHUNK):
            dmax = z
            lo0 = inf
            lo1 = inf
            lo2 = inf
            hi0 = -inf
            hi1 = -inf
            hi2 = -inf
            for i in range(np.uint64(c * size), np.uint64(min(n, (c + 1) * size))):
                for a in range(DIM):
                    x, v = wall(pos[a, i], vel[a, i], lows[a], highs[a], rest, delta, PER[a])
                    pos[a, i] = x
                    vel[a, i] = v
                if OBST:
                    obstacles(pos, vel, i, obst, lows, highs, rest, delta, DIM, (P0, P1, P2))
                if PKPOS:
                    for a in range(DIM):
                        pk[i, a] = pos[a, i]
                r2 = z
                for a in range(DIM):
                    d, dl, dh = displacement(pos[a, i], ref[a, i], lows[a], highs[a], near,
                                             PER[a], MIRROR)
                    if a == 0:
                        lo0 = min(lo0, dl)
                        hi0 = max(hi0, dh)
                    elif a == 1:
                        lo1 = min(lo1, dl)
                        hi1 = max(hi1, dh)
                    else:
                        lo2 = min(lo2, dl)
                        hi2 = max(hi2, dh)
                    r2 += d * d
                if not (r2 == r2):
                    r2 = inf
                dmax = max(dmax, r2)
            part[c, 1] = dmax
            part[c, 2] = lo0
            part[c, 3] = lo1
            part[c, 4] = lo2
            part[c, 5] = hi0
            part[c, 6] = hi1
            part[c, 7] = hi2

    @pjit
    def watch_pass(P, n, prm, part):
        """The watch's flags (into part's row 0), and update_pass's result."""
        pos, vel, rho, flags = P.pos, P.vel, P.density, P.flags
        vmax2 = prm[L.VMAX2]
        rhomax = prm[L.RHOMAX]
        size = (n + NCHUNK - 1) // NCHUNK
        for c in prange(NCHUNK):
            nbad = 0
            for i in range(np.uint64(c * size), np.uint64(min(n, (c + 1) * size))):
                ok = True
                v2 = prm[L.ZERO]
                for a in range(DIM):
                    x = pos[a, i]
                    v = vel[a, i]
                    if not (np.isfinite(x) and np.isfinite(v)):
                        ok = False
                    v2 += v * v
                code = watch_code(ok, v2, rho[i], vmax2, rhomax)
                flags[i] = code
                if code != 0:
                    nbad += 1
            part[c, 0] = nbad
        return reduce_parts(part, prm[L.ZERO], prm[L.INF])

    return kick_drift_pass, walls_pass, watch_pass
