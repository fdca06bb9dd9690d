"""Divergence-free SPH (DFSPH, Bender & Koschier 2015, 2017): its phases, the passes that
compute them, and its time step, bound to the flow speed rather than the speed of sound.

A step, after SPlisHSPlasH's TimeStepDFSPH (the method; the code is sphsim's own):

- lists and density: WCSPH's passes (the kernel sum, the packed rows without a pressure);
- factor: per particle alpha_i = 1 / (|sum_j m grad W_ij|^2 + sum_j |m grad W_ij|^2), the
  diagonal of the pressure system (a pair pass over the kept lists);
- divergence solve: velocity corrections until the mean positive density rate, times a step
  at the flow limit, is below solver.divergence_tolerance;
- forces: the non-pressure accelerations (viscosity, gravity: WCSPH's force pass without the
  pressure) and the time step from them; kick: v += dt a;
- density solve: velocity corrections until the mean compression of the predicted density
  rho* = rho + dt drho/dt is below solver.density_tolerance;
- update: x += dt v (WCSPH's update pass without its kick), walls, obstacles, the watch.

Each solve iteration is two pair passes: the rate pass (drho/dt_i = sum_j m v_ij . grad W_ij,
and from it the pressure q_i = p_i / rho_i^2 that removes i's error alone, Jacobi-like,
q_i = alpha_i (rho*_i - rho0) / dt^2) and WCSPH's pressure-force pass with the variational
form, which is a_i = -sum_j m (q_i + q_j) grad W_ij: the packed rows' pressure term is q. A
kick pass applies it. Both solves are warm-started with the pressures they summed at the
previous step (the summed pressures follow the particles through a list build's reorder, and
are part of a checkpoint, so a --resume continues bit for bit); a block that starts at rest
starts at its hydrostatic pressure.

The per-iteration error is summed per chunk of the half-pair plan and then over the chunks in
their order (chunks.py): the sum, and so the iteration count, does not depend on the thread
count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from . import density, forces, integrator, search
from . import layout as L
from . import wcsph
from .chunks import MAX_CHUNKS, NCOLOUR, chunk_tasks, finished_range, task_chunk, written_range
from .geometry import min_image, mirror_point, walls_of
from .scheme import DtLimits, Phase, Scheme, Step
from ..jit import jit, pjit
from ..physics import kernels

FACTOR, DIVERGENCE, DENSITY = 0, 1, 2  # what a solve pass computes (a literal when built)
# the share of the last step's summed pressure each solve starts from (build_warm_pass):
# the density solve's whole (its iterations may lower it), the divergence solve's half
WARM_START = (1.0, 0.5)
# the Jacobi iteration's relaxation: at 1 (the exact diagonal, alpha) the iterations of a
# 40-layer resting tank diverged; at 0.5 (IISPH's) they converge (docs/dfsph.md)
RELAX = 0.5
WALL_RELAX = 0.25


@jit
def pair_segment(T, i, seg, me, walls, rows, prm, lengths, DIM, P0, P1, P2, GHOSTS, SCATTER,
                 NOSLIP, MODE):
    """Over the entries seg = (row, a, b) of i's row (rows = (nbr, pk, W), pk flat), the
    sums of the factor (MODE FACTOR: sum_j m grad W_ij and sum_j |m grad W_ij|^2) or of the
    density rate (sum_j m (v_i - v_j) . grad W_ij); with SCATTER each pair's terms are also
    added to W[j] (grad W_ji = -grad W_ij, the rate symmetric). Ghosts (GHOSTS: across
    `walls`) are mirrored as in forces.force_segment. me = (x, y, z, vx, vy, vz) of i.
    Returns (gx, gy, gz, s): the gradient sum and the squares' sum, or (rate, 0, 0, 0)."""
    lx, ly, lz = lengths
    nbr, pk, W = rows
    row, a, b = seg
    xi, yi, zi, vxi, vyi, vzi = me
    wx, wy, wz = walls
    z = prm[L.ZERO]
    m = prm[L.MASS]
    tiny2 = prm[L.TINY2]
    g = L.block(prm, L.GRADIENT)
    gx = z
    gy = z
    gz = z
    s = z
    base = np.uint64(row)
    for k in range(np.uint64(a), np.uint64(b)):
        e = nbr[base + k]
        j = np.uint32(e & L.JMASK)
        q = np.uint64(j) * np.uint64(L.PACK)
        xj = pk[q]
        yj = pk[q + np.uint64(1)]
        zj = pk[q + np.uint64(2)] if DIM == 3 else z
        vxj = pk[q + np.uint64(DIM)]
        vyj = pk[q + np.uint64(DIM + 1)]
        vzj = pk[q + np.uint64(DIM + 2)] if DIM == 3 else z
        if GHOSTS:
            S = e >> L.JBITS
            xj, yj, zj = mirror_point(xj, yj, zj, S, wx, wy, wz, DIM)
            if NOSLIP:
                vxj = -vxj
                vyj = -vyj
                vzj = -vzj
            else:
                vxj, vyj, vzj = mirror_point(vxj, vyj, vzj, S, z, z, z, DIM)
        dx, dy, dz, r2 = min_image(xi - xj, yi - yj, zi - zj, lx, ly, lz, DIM, P0, P1, P2)
        if r2 > tiny2:  # (coincident particles: no direction, no term)
            # grad_i W_ij = -gr (x_i - x_j), gr = |grad W| / r (the pressure force's gradient)
            f = m * kernels.grad(T, np.sqrt(r2), g)
            if MODE == FACTOR:
                ff = f * f * r2
                gx -= f * dx
                gy -= f * dy
                gz -= f * dz
                s += ff
                if SCATTER:
                    u = np.uint64(j) * np.uint64(4)
                    W[u] += f * dx
                    W[u + np.uint64(1)] += f * dy
                    W[u + np.uint64(2)] += f * dz
                    W[u + np.uint64(3)] += ff
            else:
                rt = -f * ((vxi - vxj) * dx + (vyi - vyj) * dy + (vzi - vzj) * dz)
                gx += rt
                if SCATTER:
                    W[np.uint64(j) * np.uint64(4)] += rt
    return gx, gy, gz, s


def build_solve_pass(ch: L.Choices, MODE: int):
    """A pair pass over the kept lists' entries within h (as the force pass reads them),
    computing the factors (MODE FACTOR: alpha, and the largest |v|^2, returned) or one
    iteration's density rate and pressure (DIVERGENCE or DENSITY): q_i = alpha_i e_i scale,
    e_i = max(drho/dt_i, 0) (divergence, scale 1: its kick takes dt = 1) or
    max(rho_i + dt drho/dt_i - rho0, 0) (density, scale 1 / dt^2), written to the packed
    rows' pressure term and added to warm[k] (the solve's summed pressure); returns
    sum_i e_i, summed per task and then over the tasks in order. Each pair once where the
    lists hold it once (chunks.py), as the density and force passes."""
    T = ch.terms
    DIM = ch.dim
    P0, P1, P2 = ch.periodic
    MIRROR = ch.mirror
    NOSLIP = ch.noslip
    HALF = L.half_pairs(ch)
    NC = NCOLOUR if HALF else 1
    ST, SR, _ = L.pack_slots(DIM)
    WARM = 0 if MODE == DENSITY else 1

    @pjit
    def solve_pass(P, ls, n, prm, dt, scale, W, alpha, warm, sums):
        """P: state.Particles (its packed rows filled, their velocities current), ls:
        state.Lists; W (capacity, 4) scratch, alpha (capacity,), warm (2, capacity): the two
        solves' summed pressures; sums (MAX_CHUNKS + 1,) float64 scratch."""
        vel, pk, rho, prs = P.vel, P.packed, P.density, P.pressure
        nbr, off, nn, nr, ng, ref = (ls.entries, ls.start, ls.near, ls.real, ls.near_ghosts,
                                     ls.at_build)
        z = prm[L.ZERO]
        one = prm[L.ONE]
        rho0 = prm[L.RHO0]
        lx = prm[L.DHI] - prm[L.DLO]
        ly = prm[L.DHI + 1] - prm[L.DLO + 1]
        lz = prm[L.DHI + 2] - prm[L.DLO + 2]
        size, nchunk = ls.chunks[0], ls.chunks[1]
        pkf = pk.reshape(pk.size)
        Wf = W.reshape(W.size)
        for colour in range(NC):
            for t in prange(chunk_tasks(nchunk, colour, NC)):
                c = task_chunk(t, colour, NC)
                if 0 <= c < nchunk:
                    if HALF and colour == 0:
                        a, b = written_range(c, NC, size, n)
                        for i in range(np.uint64(a), np.uint64(b)):
                            for k in range(4):
                                W[i, k] = z
                    for i in range(np.uint64(c * size), np.uint64(min(n, (c + 1) * size))):
                        me = (pk[i, 0], pk[i, 1], pk[i, 2] if DIM == 3 else z,
                              vel[0, i], vel[1, i], vel[2, i] if DIM == 3 else z)
                        rows = (nbr, pkf, Wf)
                        gx, gy, gz, s = pair_segment(T, i, (off[i], 0, nn[i]), me, (z, z, z),
                                                     rows, prm, (lx, ly, lz), DIM, P0, P1, P2,
                                                     False, HALF, NOSLIP, MODE)
                        if MIRROR and ng[i] > 0:
                            walls = walls_of(ref[0, i], ref[1, i], ref[DIM - 1, i], prm, DIM,
                                             P0, P1, P2)
                            hx, hy, hz, hs = pair_segment(T, i, (off[i], nr[i], nr[i] + ng[i]),
                                                          me, walls, rows, prm, (lx, ly, lz),
                                                          DIM, P0, P1, P2, True, False, NOSLIP,
                                                          MODE)
                            gx += hx
                            gy += hy
                            gz += hz
                            s += hs
                        if HALF:
                            W[i, 0] += gx
                            W[i, 1] += gy
                            W[i, 2] += gz
                            W[i, 3] += s
                        else:
                            W[i, 0] = gx
                            W[i, 1] = gy
                            W[i, 2] = gz
                            W[i, 3] = s
                if colour == NC - 1:  # the chunks whose sums are complete (chunks.chunk_tasks)
                    a, b = finished_range(t, NC, size, nchunk, n)
                    acc = 0.0  # (float64: the error of 10^6 particles summed in float32 drifts)
                    for i in range(np.uint64(a), np.uint64(b)):
                        if MODE == FACTOR:
                            d = W[i, 0] * W[i, 0] + W[i, 1] * W[i, 1] + W[i, 2] * W[i, 2] + W[i, 3]
                            alpha[i] = one / d if d > z else z  # (a lone particle: no pressure)
                            v2 = vel[0, i] * vel[0, i] + vel[1, i] * vel[1, i]
                            if DIM == 3:
                                v2 += vel[2, i] * vel[2, i]
                            acc = max(acc, np.float64(v2))
                        else:
                            # projected Jacobi on the summed pressure (it stays >= 0: a
                            # decompressed particle, at a free surface, takes none): the
                            # increment goes to the packed rows, the sum to warm
                            if MODE == DENSITY:
                                e = rho[i] + dt * W[i, 0] - rho0
                            else:
                                e = W[i, 0]
                            q0 = warm[WARM, i]
                            om = RELAX
                            if MIRROR:
                                # near a wall i pushes a neighbour j twice (the pair, and
                                # j's ghost of i), which alpha does not count: there the
                                # iterations overshot and rang (a corner flung particles out)
                                om = WALL_RELAX if ng[i] > 0 else RELAX
                            qn = max(q0 + om * alpha[i] * e * scale, z)
                            pk[i, ST] = qn - q0
                            warm[WARM, i] = qn
                            # the residual of the complementarity problem (q >= 0, e <= 0,
                            # q e = 0): a compression anywhere, an expansion where a
                            # pressure acts (counting compression only, a solve that pushed
                            # too hard from its warm start stopped at once, and a resting
                            # tank gained energy)
                            acc += np.float64(abs(e) if qn > z else max(e, z))
                    sums[t] = acc
        total = 0.0
        for t in range(chunk_tasks(nchunk, NC - 1, NC)):
            total = max(total, sums[t]) if MODE == FACTOR else total + sums[t]
        return total

    return solve_pass


def build_kick_pass(ch: L.Choices):
    """v += dt a, the packed rows' velocities with it (the next rate pass reads them)."""
    DIM = ch.dim

    @pjit
    def kick_pass(P, n, dt):
        vel, acc, pk = P.vel, P.acc, P.packed
        for i in prange(n):
            for a in range(DIM):
                v = vel[a, i] + dt * acc[i, a]
                vel[a, i] = v
                pk[i, DIM + a] = v

    return kick_pass


def build_warm_pass(ch: L.Choices):
    """The warm start of solve k: the packed rows' pressure term, and its summed pressure
    warm[k], = scale x the pressure it summed at the previous step (WARM_START)."""
    ST, _, _ = L.pack_slots(ch.dim)

    @pjit
    def warm_pass(P, n, warm, k, scale):
        pk = P.packed
        for i in prange(n):
            q = warm[k, i] * scale
            pk[i, ST] = q
            warm[k, i] = q

    return warm_pass


@pjit
def pressure_out(P, n, warm):
    """The pressure [Pa] the density solve summed: p = q rho^2 (the field written out)."""
    rho, prs = P.density, P.pressure
    for i in prange(n):
        prs[i] = warm[0, i] * rho[i] * rho[i]


class DFSPH(Scheme):
    name = "dfsph"
    title = "divergence-free SPH: the pressure solved for, steps bound to the flow speed"
    phases = (
        Phase("lists", "the grid, the sort by cell and the neighbour search (when the lists "
              "may miss a pair)", "lists"),
        Phase("density", "the kernel sum over the lists", "density"),
        Phase("factor", "the factors alpha of the pressure solves", "factor"),
        Phase("divergence", "the divergence-free solve (its iterations' pair passes)",
              "divergence"),
        Phase("forces", "viscosity and gravity, the time step, and their kick", "forces"),
        Phase("pressure_solve", "the constant-density solve (its iterations' pair passes)",
              "pressure_solve"),
        Phase("update", "x += dt v, walls, obstacles, the watch", "update"),
    )

    def compile(self, ch: L.Choices, phased: bool) -> dict:
        viscous = ch.viscosity != "none" or ch.artificial != "none"
        passes = {"search": search.build_search_pass(ch),
                  "density": density.build_density_pass(ch, with_pressure=False),
                  "factor": build_solve_pass(ch, FACTOR),
                  "divergence": build_solve_pass(ch, DIVERGENCE),
                  "constant_density": build_solve_pass(ch, DENSITY),
                  "pressure_force": forces.build_force_pass(ch, True, False, False),
                  "kick": build_kick_pass(ch), "warm": build_warm_pass(ch),
                  "update": integrator.build_update_pass(ch, kick=False)}
        if viscous:
            passes["forces"] = forces.build_force_pass(ch, False, True, False, gravity=True)
        return passes

    def run(self, phased: bool) -> dict:
        # the phases are passes of their own in both steps (phased: the same units)
        return {"lists": wcsph.lists, "density": wcsph.density_and_pressure,
                "factor": factor, "divergence": divergence, "forces": nonpressure,
                "pressure_solve": pressure_solve, "update": update}

    def units(self, phased: bool) -> tuple[str, ...]:
        return tuple(p.name for p in self.phases)

    def dt_limits(self, sim, amax2: float, vmax2: float) -> DtLimits:
        """The CFL limits [s] on the flow (sim: the Simulation, for h, solver.cfl, the
        viscosity): flow cfl (h/2) / |v|max, force cfl sqrt((h/2) / |a|max) (the
        non-pressure acceleration), viscosity cfl (h/2)^2 / nu, nu the physical viscosity
        or the artificial one's alpha c h / (2 (dim + 2)) (explicit terms)."""
        hh = 0.5 * sim.h
        cfl = sim.scene["solver.cfl"]
        v = math.sqrt(vmax2)
        flow = cfl * hh / v if v > 0 else math.inf
        force = cfl * math.sqrt(hh / math.sqrt(amax2)) if amax2 > 0 else math.inf
        nu = sim.nu_est + sim.scene["viscosity.alpha"] * sim.c * sim.h / (2 * (sim.dim + 2))
        visc = cfl * hh * hh / nu if nu > 0 else math.inf
        return DtLimits(math.inf, force, visc, flow)

    # -- the scheme's state on a stepper ------------------------------------------
    def allocate(self, s) -> None:
        """The arrays DFSPH keeps on a stepper: W (the pair sums), alpha, warm (the two solves'
        summed pressures, carried through the reorder of a list build), the tasks' sums, and
        what the last step's solves did."""
        cap, dt = s.capacity, s.dtype
        s.W = np.zeros((cap, 4), dt)
        s.alpha = np.zeros(cap, dt)
        s.warm = np.zeros((2, cap), dt)
        s.sums = np.zeros(MAX_CHUNKS + 1, np.float64)
        s.carried = (s.warm,)
        s.solver = dict(iterations=0, divergence_iterations=0, density_error=0.0,
                        divergence_error=0.0, failure=None)
        s.dt_ref = 0.0
        # (a Simulation sets these from the scene: solver.* as fractions, and the flow
        # limit of a step; an empty stepper that only compiles keeps these)
        s.scene_solver = dict(density_tolerance=5e-4, divergence_tolerance=1e-3,
                              min_iterations=2, max_iterations=100)
        s.dt_ref_rule = None


# -- what each unit of a step runs (fn(stepper, step)) -----------------------

def factor(s, st: Step) -> None:
    """alpha, and the flow limit of the step at its start: the divergence solve's scale."""
    v2 = s.passes["factor"](s.particles, s.lists, s.n, s.prm, s.dtype.type(0), s.dtype.type(0),
                            s.W, s.alpha, s.warm, s.sums)
    s.dt_ref = s.dt_ref_rule(float(v2)) if s.dt_ref_rule is not None else 0.0


def _solve(s, mode: str, dt: float, scale: float, kick_dt: float, tol: float, lo: int, hi: int):
    """A solve's iterations: the warm start, then rate pass, pressure force and kick until
    the error (the rate pass's sum over n, over rho0, times errscale) is at most tol after at
    least lo iterations, or hi iterations. Returns (iterations, error)."""
    p, n, prm, P, ls = s.passes, s.n, s.prm, s.particles, s.lists
    k = 0 if mode == "constant_density" else 1
    dtt, sc, kdt = s.dtype.type(dt), s.dtype.type(scale), s.dtype.type(kick_dt)
    rho0 = float(prm[L.RHO0])
    errscale = (1.0 if mode == "constant_density" else dt) / (max(n, 1) * rho0)
    p["warm"](P, n, s.warm, k, s.dtype.type(WARM_START[k]))
    p["pressure_force"](P, ls, n, prm, s.tmax)
    p["kick"](P, n, kdt)
    it = 0
    while True:
        err = p[mode](P, ls, n, prm, dtt, sc, s.W, s.alpha, s.warm, s.sums) * errscale
        if (err <= tol and it >= lo) or it >= hi or not math.isfinite(err):
            return it, err
        p["pressure_force"](P, ls, n, prm, s.tmax)
        p["kick"](P, n, kdt)
        it += 1


def divergence(s, st: Step) -> None:
    sc = s.scene_solver
    it, err = _solve(s, "divergence", s.dt_ref, 1.0, 1.0, sc["divergence_tolerance"],
                     0, sc["max_iterations"])
    s.solver["divergence_iterations"] = it
    s.solver["divergence_error"] = err


def nonpressure(s, st: Step) -> None:
    """Viscosity and gravity, the step from them, and v += dt a."""
    n, P = s.n, s.particles
    if "forces" in s.passes:
        a2, v2 = s.passes["forces"](P, s.lists, n, s.prm, s.tmax)
    else:
        P.acc[:n] = 0.0
        a2, v2 = forces.gravity_pass(P, n, s.prm)
    st.dt = st.dt_rule(float(a2), float(v2))
    s.passes["kick"](P, n, s.dtype.type(st.dt))


def pressure_solve(s, st: Step) -> None:
    sc = s.scene_solver
    dt = st.dt
    it, err = _solve(s, "constant_density", dt, 1.0 / (dt * dt) if dt > 0 else 0.0, dt,
                     sc["density_tolerance"], sc["min_iterations"], sc["max_iterations"])
    s.solver["iterations"] = it
    s.solver["density_error"] = err
    pressure_out(s.particles, s.n, s.warm)
    s.solver["failure"] = None
    if not err <= sc["density_tolerance"] and s.n:
        s.solver["failure"] = dict(kind="constant-density", iterations=it, error=err,
                                   tolerance=sc["density_tolerance"])


def update(s, st: Step) -> None:
    """x += dt v, walls, the watch; after a solve that did not converge, the ten particles
    most compressed in its last prediction are flagged too (the watch's UNCONVERGED)."""
    n = s.n
    nb = s.note_motion(s.passes["update"](s.particles, s.lists.at_build, n,
                                          s.dtype.type(st.dt), s.prm, s.obst, s.upart))
    if s.solver["failure"] is not None:
        pred = s.rho[:n] + st.dt * s.W[:n, 0]
        worst = np.argsort(-pred, kind="stable")[:10]
        s.flags[worst] = np.where(s.flags[worst] == 0, integrator.UNCONVERGED, s.flags[worst])
        nb = int(np.count_nonzero(s.flags[:n]))
    st.nbad = nb
