"""One solver step, assembled from the passes the scene's choices compile.

Phases (the paper's Figures 3-4, plus the grid): grid (bounding box, cells,
counting sort, reorder), density (neighbour search + density), pressure
(equation of state), pressure_force, viscosity_force (absent when the scene
has no viscosity), external (gravity, time-step maxima), update (symplectic
Euler, walls, obstacles, watch). Each phase is one jitted call; the time of
each is taken around it, which costs two clock reads per phase per step.

Neighbour lists are kept over steps (a Verlet list with a skin of
kernel.skin x h): the grid is built, the particles sorted and the
neighbour search run only when the list is stale: it may miss a pair
(Stepper.update: the relative displacement of two particles may have
reached the skin; measured in the update pass), or
the state was set from outside (start, resume, emitted particles, a written
frame: so a run and its --resume rebuild at the same steps and stay bit for
bit equal). Other steps sum the density over the kept lists. The grid and
density phases therefore include the builds, averaged over the steps.

All arrays are allocated here, once; a step allocates nothing (the neighbour
list grows, rarely, when a compressed state has more neighbours than it holds).
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from . import eos, forces, grid, integrator, precompile
from . import layout as L

PHASES = ("grid", "density", "pressure", "pressure_force", "viscosity_force", "external", "update")
FUSED_PHASES = ("grid", "density", "forces", "update")
ROW_ROOM = 1.15  # the neighbour list is allocated with this much room over its rows ...
ROW_SHRINK = 0.6  # ... and reallocated smaller when they fill less than this of it


@functools.lru_cache(maxsize=None)
def compiled_passes(ch: L.Choices, phased: bool = False):
    """Build (once per set of choices) the jitted passes for a scene.

    The production step (phased=False) fuses the equation of state into the
    density pass and pressure, viscosity and gravity into one force pass: four
    phases. phased=True builds the paper's seven phases as separate passes,
    for the per-phase breakdown of `sphsim bench`; the two agree to round-off (their sums
    are grouped differently)."""
    visc = ch.visc != L.VISC_NONE or ch.artificial
    passes = {"update": integrator.build_update_pass(ch),
              "search": grid.build_search_pass(ch),
              "density": grid.build_list_density_pass(ch, with_eos=not phased)}
    if phased:
        passes["eos"] = eos.build_eos_pass(ch)
        passes["pack_pressure"] = forces.build_pack_pressure(ch)
        passes["pressure_force"] = forces.build_force_pass(ch, True, False, False)
        if visc:
            passes["viscosity_force"] = forces.build_force_pass(ch, False, True, True)
    else:
        passes["forces"] = forces.build_force_pass(ch, True, visc, False, external=True)
    return passes


class Stepper:
    """Holds the particle arrays (structure of arrays, shape (dim, capacity))
    and advances them one step at a time."""

    def __init__(self, ch: L.Choices, prm: np.ndarray, pos, vel, ids, capacity: int,
                 neighbours_hint: int, obstacles: np.ndarray, phased: bool = False):
        dim = ch.dim
        dt = prm.dtype
        self.ch, self.prm, self.dtype = ch, prm, dt
        self.capacity = cap = max(int(capacity), 1)
        if cap > L.MAX_PARTICLES:
            raise ValueError(f"at most {L.MAX_PARTICLES} particles are supported")
        n = pos.shape[1]
        self.n = n
        self.pos = np.zeros((dim, cap), dt)
        self.vel = np.zeros((dim, cap), dt)
        self.ids = np.zeros(cap, np.int64)
        self.pos[:, :n], self.vel[:, :n], self.ids[:n] = pos, vel, ids
        # accelerations, one row per particle (the pair passes add to a neighbour's three
        # components in one cache line; in 3D a fourth, unused slot: forces.ACC_WIDTH);
        # self.acc is the (dim, capacity) view
        self.acc_rows = np.zeros((cap, forces.acc_width(dim)), dt)
        self.acc = self.acc_rows[:, :dim].T
        self.rho = np.zeros(cap, dt)
        # packed rows for the force pass (position, velocity, pressure, 1 / rho[, rho]);
        # also the scratch of the reorder at a list build
        self.pk = np.zeros((cap, forces.PACK_WIDTH), dt)
        self.prs = np.zeros(cap, dt)
        self.flags = np.zeros(cap, np.uint8)
        self.cell = np.zeros(cap, np.int32)
        self.perm = np.zeros(cap, np.int32)
        # particle i's row of the neighbour list is nbr[off[i]:off[i] + nl[i]] (layout.py):
        # real particles in its entries :nr[i] (with half pairs those after i; those
        # closer than h first, nn[i]), then wall ghosts nr[i]:nl[i] (closer than h first:
        # ng[i]). The rows are packed chunk by chunk, the chunks' room planned from the
        # counts of the last build (need, grid.plan_regions): the list follows the mean
        # row, not the longest
        self.nn = np.zeros(cap, np.int32)
        self.nl = np.zeros(cap, np.int32)
        self.nr = np.zeros(cap, np.int32)
        self.ng = np.zeros(cap, np.int32)
        self.plan = np.zeros(2, np.int64)  # the half-pair passes' chunks (grid.chunk_plan)
        self.tmax = np.zeros((grid.MAX_CHUNKS + 1, 2), dt)  # the force pass's per-task maxima
        self.ref = np.zeros((dim, cap), dt)  # positions at the last list build
        self.stale = True  # the list must be rebuilt before the next density
        self.builds = 0  # list builds so far
        hint = max(8, int(neighbours_hint))
        # a first guess of a row (with half pairs about half the neighbours, plus room):
        # a row that outgrows it is planned anew from its count at the first build
        self.need_hint = hint // 2 + 4 if L.half_pairs(ch) else hint
        self.need = np.full(cap, self.need_hint, np.int32)
        self.off = np.zeros(cap, np.int64)
        self.reg = np.zeros(grid.MAX_REGIONS + 1, np.int64)  # the search's chunks' regions
        self.nbr = np.zeros(2 * cap, np.int32)  # allocated at the first build (_plan_regions)
        self.replans = 0  # searches redone because a chunk outgrew its region
        self.region_pad = grid.REGION_PAD  # (tests set 0 to make the regions tight)
        self.max_cells = max(2 * cap, 1024)
        self.cstart = np.zeros(self.max_cells + 1, np.int32)
        self.box = np.zeros((2, 3), dt)
        self.part = np.zeros((grid.NCHUNK, 2, 3), dt)
        self.upart = np.zeros((grid.NCHUNK, 8), dt)  # the update pass's per-chunk results
        self.gi = np.zeros(4, np.int64)
        self.gf = np.zeros(9, np.float64)
        self.periodic = np.array(ch.periodic, np.bool_)
        self.cell_min = float(prm[L.HC]) / L.REACH
        self.dlo = prm[L.DLO:L.DLO + 3].astype(np.float64)
        self.dhi = prm[L.DHI:L.DHI + 3].astype(np.float64)
        self.obst = np.ascontiguousarray(obstacles, dtype=dt).reshape(-1, 2, dim)
        self.phased = phased
        self.passes = compiled_passes(ch, phased)
        self.phases = PHASES if phased else FUSED_PHASES
        self.phase_time = dict.fromkeys(self.phases, 0.0)
        self.compile_report: dict | None = None  # set by prepare(), before the first pass

    # -- phases ------------------------------------------------------------
    def build_grid(self):
        """Sort the particles by cell (after which the lists must be built: search)."""
        self.sort_cells()
        self.reorder()

    def sort_cells(self):
        """The grid over the particles' bounding box, their cells and the counting sort."""
        n = self.n
        grid.bounding_box(self.pos, n, self.part, self.box)
        grid.plan_grid(self.box, self.ch.dim, self.cell_min, self.max_cells, self.periodic,
                       self.dlo, self.dhi, L.REACH, self.gi, self.gf)
        grid.assign_cells(self.pos, n, self.gi, self.gf, self.cell)
        grid.counting_sort(self.cell, n, self.gi[3], self.cstart, self.perm)

    def reorder(self):
        """Put the particles in the order of the sort (sort_cells)."""
        n = self.n
        # reorder through scratch space the build overwrites anyway: pk (repacked by
        # the density pass) and the neighbour list (rebuilt next), not extra buffers.
        # The positions last: their new order stays in pk's position slots, where the
        # list density reads them (layout.vector_density)
        dim = self.ch.dim
        for arr in (self.vel, self.pos):
            scratch = self.pk[:, :dim].T
            grid.gather_vec(arr, self.perm, n, scratch)
            arr[:, :n] = scratch[:, :n]
        iscratch = self.nbr[: 2 * n].view(np.int64)  # (at least 2 capacity entries)
        grid.gather_int(self.ids, self.perm, n, iscratch)
        self.ids[:n] = iscratch
        grid.gather_int(self.need, self.perm, n, self.cell)  # the counts move with them
        self.need[:n] = self.cell[:n]

    def density(self, build: bool = True):
        """The density (and, in the production step, the pressure) over the neighbour
        lists; with `build` the lists are built first (after build_grid)."""
        if build:
            self.search()
        self.sum_density()

    def search(self):
        """Build the neighbour lists (after build_grid)."""
        search = self.passes["search"]
        self.builds += 1
        self.stale = False
        size = grid.region_chunk(self.n)
        reg = self.reg[: -(-self.n // size) + 1]
        while True:
            self._plan_regions(reg, size)
            over, reach = search(self.pos, self.n, self.cstart, self.gi, self.gf, self.prm,
                                 self.nbr, self.off, self.need, self.nl, self.nr, self.ref,
                                 reg, size)
            if over == 0:
                grid.chunk_plan(self.n, reach, self.plan)
                # the new rows are not partitioned: the density tests every entry
                n = self.n
                self.nn[:n] = self.nr[:n]
                np.subtract(self.nl[:n], self.nr[:n], out=self.ng[:n])
                break
            # a chunk outgrew its region (a compressed state, a first guess too small):
            # need now holds every row's count; plan the regions from it and redo
            self.replans += 1

    def sum_density(self):
        """The density (and pressure) over the kept lists."""
        self.passes["density"](self.pos, self.vel, self.n, self.prm, self.nbr, self.off, self.nn,
                               self.nr, self.ng, self.nl, self.rho, self.prs, self.pk, self.ref,
                               self.plan)

    def _plan_regions(self, reg, size):
        """Lay the search's chunks out for a build (grid.plan_regions); the list is
        reallocated only when they outgrow it or fill less than ROW_SHRINK of it (then with
        ROW_ROOM spare). One more entry at its end takes an overflowed chunk's writes."""
        total = int(grid.plan_regions(self.need, self.n, size, self.region_pad, reg)) + 1
        have = self.nbr.size
        if total > have or (total < ROW_SHRINK * have and have > 2 * self.capacity):
            self.nbr = np.zeros(max(int(total * ROW_ROOM), 2 * self.capacity), np.int32)

    def moved(self) -> None:
        """After positions were changed by hand (tests) and the lists kept: copy them to
        the packed rows' position slots, which the list density reads with
        layout.vector_density (the update pass and a list build's reorder do so)."""
        n, dim = self.n, self.ch.dim
        self.pk[:n, :dim] = self.pos[:, :n].T

    def row(self, i: int) -> np.ndarray:
        """Particle i's entries at the last build (a view: nbr[off[i]:off[i] + nl[i]])."""
        return self.nbr[self.off[i]: self.off[i] + self.nl[i]]

    def forces(self):
        """Pressure, viscosity and gravity accelerations (production step); returns the
        maxima of |a|^2 and |v|^2 for the time step."""
        n = self.n  # (the density pass has packed the rows)
        return self.passes["forces"](self.pos, self.vel, self.rho, self.prs, self.pk, n,
                                     self.nbr, self.off, self.nn, self.nr, self.ng, self.prm,
                                     self.acc_rows, self.ref, self.plan, self.tmax)

    def update(self, dt) -> int:
        """Advance by dt; mark the list stale once it may miss a pair. Returns the number
        of particles the watch flagged.

        A pair missing from the list was at least (1 + skin) h apart at the build, so
        it is still farther than h while its relative displacement |d_i - d_j| stays
        below skin h (for a wall ghost, d_j mirrored). Two bounds on it, the list kept
        while either holds: twice the largest displacement, and the diagonal of the
        bounding box of all displacements (with the mirrored ones of the particles
        near a wall): a fluid that moves together, such as a surge along the floor,
        keeps its lists longer under the second."""
        nbad, d2, l0, l1, l2, h0, h1, h2 = self.passes["update"](
            self.pos, self.vel, self.acc_rows, self.rho, self.n, self.dtype.type(dt), self.prm,
            self.obst, self.flags, self.ref, self.upart, self.pk)
        skin2 = float(self.prm[L.SKIN2])  # (skin h / 2)^2
        if not d2 <= skin2:
            box2 = (float(h0) - float(l0)) ** 2 + (float(h1) - float(l1)) ** 2
            if self.ch.dim == 3:
                box2 += (float(h2) - float(l2)) ** 2
            if not (box2 <= 4.0 * skin2 and math.isfinite(d2)):  # inf: a NaN position
                self.stale = True
        return nbad

    def neighbours(self, i: int) -> np.ndarray:
        """Particle i's entries closer than h at the last density: i itself, with half
        pairs the particles before it that list it (layout.py), and the first entries of
        its real and ghost segments."""
        r = self.row(i)
        lower = np.array([i], np.int32)
        if L.half_pairs(self.ch):
            out = np.zeros(max(self.n, 1), np.int32)
            m = grid.lower_partners(self.nbr, self.off, self.nn, self.n, i, out)
            lower = np.concatenate([out[:m], lower])
        return np.concatenate([lower, r[: self.nn[i]],
                               r[self.nr[i]: self.nr[i] + self.ng[i]]])

    def neighbour_counts(self) -> np.ndarray:
        """Per particle, the entries closer than h (the particle itself included)."""
        n = self.n
        counts = 1 + self.nn[:n] + (self.ng[:n] if self.ch.mirror else 0)
        if L.half_pairs(self.ch):
            lower = np.zeros(max(n, 1), np.int64)
            grid.lower_partners(self.nbr, self.off, self.nn, n, -1, lower)
            counts = counts + lower[:n]
        return counts

    def neighbour_pass(self):
        """Grid, density and pressure only (the start-up summary and frame 0)."""
        if self.compile_report is None:
            self.prepare()
        self.build_grid()
        self.density()
        if self.phased:
            self.eos()

    def step(self, dt_rule):
        """One step. dt_rule(amax2, vmax2) -> dt is called once forces are known.
        Returns (dt, nbad)."""
        if self.compile_report is None:
            self.prepare()
        if self.phased:
            return self._step_phased(dt_rule)
        pt = self.phase_time
        clock = time.perf_counter
        t0 = clock()
        build = self.stale
        if build:
            self.build_grid()
        t1 = clock()
        self.density(build)
        t2 = clock()
        amax2, vmax2 = self.forces()
        dt = dt_rule(float(amax2), float(vmax2))
        t3 = clock()
        nbad = self.update(dt)
        t4 = clock()
        pt["grid"] += t1 - t0
        pt["density"] += t2 - t1
        pt["forces"] += t3 - t2
        pt["update"] += t4 - t3
        return dt, nbad

    # the phased step's passes (bench's per-phase breakdown)
    def eos(self):
        self.passes["eos"](self.rho, self.n, self.prm, self.prs)

    def pair_force(self, name):
        """The pressure_force or viscosity_force pass (the first packs the pressures)."""
        if name == "pressure_force":
            self.passes["pack_pressure"](self.prs, self.n, self.pk)
        self.passes[name](self.pos, self.vel, self.rho, self.prs, self.pk, self.n, self.nbr,
                          self.off, self.nn, self.nr, self.ng, self.prm, self.acc_rows, self.ref,
                          self.plan, self.tmax)

    def external(self):
        return forces.external_pass(self.acc_rows, self.vel, self.n, self.prm)

    def _step_phased(self, dt_rule):
        pt = self.phase_time
        clock = time.perf_counter
        t0 = clock()
        build = self.stale
        if build:
            self.build_grid()
        t1 = clock()
        self.density(build)
        t2 = clock()
        self.eos()
        t3 = clock()
        self.pair_force("pressure_force")
        t4 = clock()
        if "viscosity_force" in self.passes:
            self.pair_force("viscosity_force")
        t5 = clock()
        amax2, vmax2 = self.external()
        dt = dt_rule(float(amax2), float(vmax2))
        t6 = clock()
        nbad = self.update(dt)
        t7 = clock()
        pt["grid"] += t1 - t0
        pt["density"] += t2 - t1
        pt["pressure"] += t3 - t2
        pt["pressure_force"] += t4 - t3
        pt["viscosity_force"] += t5 - t4
        pt["external"] += t6 - t5
        pt["update"] += t7 - t6
        return dt, nbad

    # -- compiling ---------------------------------------------------------
    @classmethod
    def empty(cls, ch: L.Choices, prm: np.ndarray, obstacles, phased: bool) -> "Stepper":
        """A stepper with no particles: its passes are those of every stepper of these
        choices (compiled_passes), and calling them computes nothing."""
        z = np.zeros((ch.dim, 0), prm.dtype)
        return cls(ch, prm, z, z, np.zeros(0, np.int64), 1, 8, obstacles, phased)

    def scratch(self) -> "Stepper":
        """An empty() stepper of this one's choices, precision and constants."""
        return Stepper.empty(self.ch, self.prm, self.obst, self.phased)

    def prepare(self) -> None:
        """Before the first pass: compile the passes, over several processes when the
        cache lacks them (precompile.py); compile_report says how."""
        self.compile_report = precompile.prepare(self)

    def compile_units(self) -> dict:
        """The calls of a step that compile, in parts that can be compiled apart
        (precompile.py): name -> a call as the step makes it. Run on a scratch() copy.
        The phased step's two pair-force passes are one function compiled twice (one
        cache index), so they stay one part."""
        units = {"cells": self.sort_cells, "reorder": self.reorder, "search": self.search,
                 "density": self.sum_density, "update": lambda: self.update(0.0)}
        if self.phased:
            units["eos"] = self.eos
            units["pair_forces"] = lambda: [self.pair_force(k) for k in
                                            ("pressure_force", "viscosity_force")
                                            if k in self.passes]
            units["external"] = self.external
        else:
            units["forces"] = self.forces
        return units

    # -- state -------------------------------------------------------------
    def add_particles(self, pos, vel, first_id: int) -> int:
        k = pos.shape[1]
        if self.n + k > self.capacity:
            k = self.capacity - self.n
        s = slice(self.n, self.n + k)
        self.pos[:, s] = pos[:, :k]
        self.vel[:, s] = vel[:, :k]
        self.ids[s] = np.arange(first_id, first_id + k)
        self.need[s] = self.need_hint
        self.n += k
        if k:
            self.stale = True
        return k

    def bytes_allocated(self) -> int:
        arrays = [self.pos, self.vel, self.ids, self.acc_rows, self.rho, self.pk, self.prs,
                  self.flags, self.cell, self.perm, self.nn, self.nl, self.nr, self.ng, self.ref,
                  self.nbr, self.off, self.need, self.reg, self.cstart]
        return int(sum(a.nbytes for a in arrays))
