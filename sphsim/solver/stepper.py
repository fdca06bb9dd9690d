"""The stepper: the solver's state (state.py's structures) and one step of a scheme
(scheme.py: a declared sequence of phases; wcsph.py the one scheme), each unit of the step
timed (two clock reads a unit a step).

Neighbour lists are kept over steps (a Verlet list with a skin of kernel.skin x h): the
grid is built, the particles sorted and the neighbour search run only when the lists are
stale: they may miss a pair (note_motion: the relative displacement of two particles may
have reached the skin; measured in the walls phase), or the state was set from outside
(start, resume, emitted particles, a written frame: so a run and its --resume rebuild at
the same steps and stay bit for bit equal). Other steps sum the density over the kept
lists. The lists unit therefore includes the builds, averaged over the steps.

All arrays are allocated here, once; a step allocates nothing (the neighbour list grows,
rarely, when a compressed state has more neighbours than it holds).
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from . import chunks, grid, precompile, search
from . import layout as L
from .scheme import Step
from .state import Cells, Lists, Particles
from .dfsph import DFSPH
from .wcsph import WCSPH

SCHEMES = {WCSPH.name: WCSPH(), DFSPH.name: DFSPH()}
ROW_ROOM = 1.15  # the neighbour list is allocated with this much room over its rows ...
ROW_SHRINK = 0.6  # ... and reallocated smaller when they fill less than this of it


@functools.lru_cache(maxsize=None)
def compiled_passes(ch: L.Choices, phased: bool = False, scheme: str = "wcsph") -> dict:
    """The jitted passes of a scheme for a set of choices (built once per set). The
    production step (phased=False) fuses the phases of each group into one pass; phased=True
    builds one pass per phase, for `sphsim bench`'s breakdown; the two agree to round-off
    (their sums are grouped differently)."""
    return SCHEMES[scheme].compile(ch, phased)


class Stepper:
    """Holds the particles, their neighbour lists and the grid, and advances them one step
    of the scheme at a time."""

    def __init__(self, ch: L.Choices, prm: np.ndarray, pos, vel, ids, capacity: int,
                 neighbours_hint: int, obstacles: np.ndarray, phased: bool = False,
                 scheme: str = "wcsph"):
        dim = ch.dim
        dt = prm.dtype
        self.ch, self.prm, self.dtype = ch, prm, dt
        self.capacity = cap = max(int(capacity), 1)
        if cap > L.MAX_PARTICLES:
            raise ValueError(f"at most {L.MAX_PARTICLES} particles are supported")
        n = pos.shape[1]
        self.n = n
        self.ids = np.zeros(cap, np.int64)
        self.ids[:n] = ids
        # the accelerations in rows (a pair pass adds a neighbour's components in one cache
        # line; in 3D a fourth, unused slot: layout.acc_width); the packed rows are also the
        # scratch of the reorder at a list build
        self.particles = Particles(
            pos=np.zeros((dim, cap), dt), vel=np.zeros((dim, cap), dt),
            acc=np.zeros((cap, L.acc_width(dim)), dt), density=np.zeros(cap, dt),
            pressure=np.zeros(cap, dt), packed=np.zeros((cap, L.PACK), dt),
            flags=np.zeros(cap, np.uint8), drho=np.zeros(cap if ch.continuity else 1, dt))
        # with the continuity equation the density is state: set by a summation once
        # (start, resume, emitted particles), then integrated
        self.summed = False
        self.pos[:, :n], self.vel[:, :n] = pos, vel
        # the rows are packed chunk by chunk, the chunks' room planned from the counts of
        # the last build (need, search.plan_regions): the list follows the mean row, not the
        # longest; entries is allocated at the first build (_plan_regions)
        self.lists = Lists(
            entries=np.zeros(2 * cap, np.int32), start=np.zeros(cap, np.int64),
            length=np.zeros(cap, np.int32), real=np.zeros(cap, np.int32),
            near=np.zeros(cap, np.int32), near_ghosts=np.zeros(cap, np.int32),
            at_build=np.zeros((dim, cap), dt), chunks=np.zeros(2, np.int64))
        self.max_cells = max(2 * cap, 1024)
        self.cells = Cells(start=np.zeros(self.max_cells + 1, np.int32),
                           shape=np.zeros(4, np.int64), frame=np.zeros(9, np.float64))
        # scratch: the binning's cells and permutation, the bounding box's chunks, the
        # force pass's per-task maxima, the update's per-chunk results
        self.cell = np.zeros(cap, np.int32)
        self.perm = np.zeros(cap, np.int32)
        self.box = np.zeros((2, 3), dt)
        self.part = np.zeros((grid.NCHUNK, 2, 3), dt)
        self.tmax = np.zeros((chunks.MAX_CHUNKS + 1, 2), dt)
        self.upart = np.zeros((grid.NCHUNK, 8), dt)
        self.stale = True  # the lists must be rebuilt before the next density
        self.builds = 0  # list builds so far
        # the largest squared displacement since the last build (inf: the grid does not
        # hold the particles): how far the probes look beyond h (probes.py)
        self.moved2 = math.inf
        hint = max(8, int(neighbours_hint))
        # a first guess of a row (with half pairs about half the neighbours, plus room):
        # a row that outgrows it is planned anew from its count at the first build
        self.need_hint = hint // 2 + 4 if L.half_pairs(ch) else hint
        self.need = np.full(cap, self.need_hint, np.int32)
        self.reg = np.zeros(search.MAX_REGIONS + 1, np.int64)  # the search's chunks' regions
        self.replans = 0  # searches redone because a chunk outgrew its region
        self.region_pad = search.REGION_PAD  # (tests set 0 to make the regions tight)
        self.periodic = np.array(ch.periodic, np.bool_)
        self.cell_min = float(prm[L.HC]) / L.REACH
        self.dlo = prm[L.DLO:L.DLO + 3].astype(np.float64)
        self.dhi = prm[L.DHI:L.DHI + 3].astype(np.float64)
        self.obst = np.ascontiguousarray(obstacles, dtype=dt).reshape(-1, 2, dim)
        self.phased = phased
        self.scheme = SCHEMES[scheme]
        self.scheme.allocate(self)
        self.passes = compiled_passes(ch, phased, scheme)
        self.phases = self.scheme.units(phased)
        run = self.scheme.run(phased)
        self._units = [(name, run[name]) for name in self.phases]
        self.phase_time = dict.fromkeys(self.phases, 0.0)
        self.compile_report: dict | None = None  # set by prepare(), before the first pass

    # -- views of the particles (the first capacity; n in use) ----------------
    @property
    def pos(self) -> np.ndarray:
        return self.particles.pos

    @property
    def vel(self) -> np.ndarray:
        return self.particles.vel

    @property
    def rho(self) -> np.ndarray:
        return self.particles.density

    @property
    def prs(self) -> np.ndarray:
        return self.particles.pressure

    @property
    def acc(self) -> np.ndarray:
        """The accelerations as a (dim, capacity) view of their rows."""
        return self.particles.acc[:, :self.ch.dim].T

    @property
    def flags(self) -> np.ndarray:
        return self.particles.flags

    # -- the step --------------------------------------------------------------
    def step(self, dt_rule):
        """One step of the scheme. dt_rule(amax2, vmax2) -> dt is called once the forces are
        known. Returns (dt, nbad)."""
        if self.compile_report is None:
            self.prepare()
        st = Step(dt_rule)
        pt = self.phase_time
        clock = time.perf_counter
        for name, run in self._units:
            t0 = clock()
            run(self, st)
            pt[name] += clock() - t0
        return st.dt, st.nbad

    def run_unit(self, name: str, dt: float = 0.0) -> Step:
        """Run one unit of the step (scheme.units) as a step runs it, the time step dt where
        the unit takes one (tests, diagnostics); returns what it handed on."""
        st = Step(lambda a2, v2: dt)
        st.dt = dt
        dict(self._units)[name](self, st)
        return st

    def neighbour_pass(self):
        """The lists, the density and the pressure only (the start-up summary, frame 0)."""
        if self.compile_report is None:
            self.prepare()
        st = Step(None)
        self.build_lists()
        # with the continuity equation: the densities from the kernel sum once, then as
        # integrated, without a step's advance (the next step's starts from this state)
        self.prm[L.DT_LAST] = 0.0
        for name, run in self._units:
            if name in ("density", "pressure"):
                run(self, st)

    # -- the lists ----------------------------------------------------------------
    def build_lists(self):
        """The grid, the particles sorted by cell, and the neighbour search."""
        self.sort_cells()
        self.reorder()
        self.search()

    def sort_cells(self):
        """The grid over the particles' bounding box, their cells and the counting sort."""
        n, c = self.n, self.cells
        grid.bounding_box(self.pos, n, self.part, self.box)
        grid.plan_grid(self.box, self.ch.dim, self.cell_min, self.max_cells, self.periodic,
                       self.dlo, self.dhi, L.REACH, c.shape, c.frame)
        grid.assign_cells(self.pos, n, c.shape, c.frame, self.cell)
        grid.counting_sort(self.cell, n, c.shape[3], c.start, self.perm)

    def reorder(self):
        """Put the particles in the order of the sort (sort_cells)."""
        n = self.n
        # reorder through scratch space the build overwrites anyway: the packed rows
        # (repacked by the density pass) and the neighbour list (rebuilt next), not extra
        # buffers. The positions last: their new order stays in the packed rows' position
        # slots, where the list density reads them (layout.vector_density)
        dim = self.ch.dim
        for arr in (*self.carried, self.vel, self.pos):
            scratch = self.particles.packed[:, :arr.shape[0]].T
            grid.gather_vec(arr, self.perm, n, scratch)
            arr[:, :n] = scratch[:, :n]
        iscratch = self.lists.entries[: 2 * n].view(np.int64)  # (at least 2 capacity entries)
        grid.gather_int(self.ids, self.perm, n, iscratch)
        self.ids[:n] = iscratch
        grid.gather_int(self.need, self.perm, n, self.cell)  # the counts move with them
        self.need[:n] = self.cell[:n]

    def search(self):
        """Build the neighbour lists (after sort_cells and reorder)."""
        run = self.passes["search"]
        self.builds += 1
        self.stale = False
        self.moved2 = 0.0
        size = search.region_chunk(self.n)
        reg = self.reg[: -(-self.n // size) + 1]
        while True:
            self._plan_regions(reg, size)
            over, reach = run(self.pos, self.n, self.cells, self.prm, self.lists, self.need,
                              reg, size)
            if over == 0:
                ls, n = self.lists, self.n
                chunks.chunk_plan(n, reach, ls.chunks)
                # the new rows are not partitioned: the density tests every entry
                ls.near[:n] = ls.real[:n]
                np.subtract(ls.length[:n], ls.real[:n], out=ls.near_ghosts[:n])
                break
            # a chunk outgrew its region (a compressed state, a first guess too small):
            # need now holds every row's count; plan the regions from it and redo
            self.replans += 1

    def _plan_regions(self, reg, size):
        """Lay the search's chunks out for a build (search.plan_regions); the list is
        reallocated only when they outgrow it or fill less than ROW_SHRINK of it (then with
        ROW_ROOM spare). One more entry at its end takes an overflowed chunk's writes."""
        total = int(search.plan_regions(self.need, self.n, size, self.region_pad, reg)) + 1
        have = self.lists.entries.size
        if total > have or (total < ROW_SHRINK * have and have > 2 * self.capacity):
            entries = np.zeros(max(int(total * ROW_ROOM), 2 * self.capacity), np.int32)
            self.lists = self.lists._replace(entries=entries)

    def note_motion(self, result) -> int:
        """After the walls phase (result: the update or watch pass's): mark the lists stale
        once they may miss a pair. Returns the number of particles the watch flagged.

        A pair missing from the list was at least (1 + skin) h apart at the build, so
        it is still farther than h while its relative displacement |d_i - d_j| stays
        below skin h (for a wall ghost, d_j mirrored). Two bounds on it, the list kept
        while either holds: twice the largest displacement, and the diagonal of the
        bounding box of all displacements (with the mirrored ones of the particles
        near a wall): a fluid that moves together, such as a surge along the floor,
        keeps its lists longer under the second."""
        nbad, d2, l0, l1, l2, h0, h1, h2 = result
        self.moved2 = float(d2)
        skin2 = float(self.prm[L.SKIN2])  # (skin h / 2)^2
        if not d2 <= skin2:
            box2 = (float(h0) - float(l0)) ** 2 + (float(h1) - float(l1)) ** 2
            if self.ch.dim == 3:
                box2 += (float(h2) - float(l2)) ** 2
            if not (box2 <= 4.0 * skin2 and math.isfinite(d2)):  # inf: a NaN position
                self.stale = True
        return nbad

    def moved(self) -> None:
        """After positions were changed by hand (tests) and the lists kept: copy them to
        the packed rows' position slots, which the list density reads with
        layout.vector_density (the update pass and a list build's reorder do so)."""
        n, dim = self.n, self.ch.dim
        self.particles.packed[:n, :dim] = self.pos[:, :n].T

    def row(self, i: int) -> np.ndarray:
        """Particle i's entries at the last build (a view)."""
        ls = self.lists
        return ls.entries[ls.start[i]: ls.start[i] + ls.length[i]]

    def neighbours(self, i: int) -> np.ndarray:
        """Particle i's entries closer than h at the last density: i itself, with half
        pairs the particles before it that list it (layout.py), and the first entries of
        its real and ghost segments."""
        ls = self.lists
        r = self.row(i)
        lower = np.array([i], np.int32)
        if L.half_pairs(self.ch):
            out = np.zeros(max(self.n, 1), np.int32)
            m = search.lower_partners(ls.entries, ls.start, ls.near, self.n, i, out)
            lower = np.concatenate([out[:m], lower])
        return np.concatenate([lower, r[: ls.near[i]],
                               r[ls.real[i]: ls.real[i] + ls.near_ghosts[i]]])

    def neighbour_counts(self) -> np.ndarray:
        """Per particle, the entries closer than h (the particle itself included)."""
        n, ls = self.n, self.lists
        counts = 1 + ls.near[:n] + (ls.near_ghosts[:n] if self.ch.mirror else 0)
        if L.half_pairs(self.ch):
            lower = np.zeros(max(n, 1), np.int64)
            search.lower_partners(ls.entries, ls.start, ls.near, n, -1, lower)
            counts = counts + lower[:n]
        return counts

    # -- compiling -----------------------------------------------------------------
    @classmethod
    def empty(cls, ch: L.Choices, prm: np.ndarray, obstacles, phased: bool,
              scheme: str = "wcsph") -> "Stepper":
        """A stepper with no particles: its passes are those of every stepper of these
        choices (compiled_passes), and calling them computes nothing."""
        z = np.zeros((ch.dim, 0), prm.dtype)
        return cls(ch, prm, z, z, np.zeros(0, np.int64), 1, 8, obstacles, phased, scheme)

    def scratch(self) -> "Stepper":
        """An empty() stepper of this one's choices, precision and constants."""
        return Stepper.empty(self.ch, self.prm, self.obst, self.phased, self.scheme.name)

    def prepare(self) -> None:
        """Before the first pass: compile the passes, over several processes when the
        cache lacks them (precompile.py); compile_report says how."""
        self.compile_report = precompile.prepare(self)

    def compile_units(self) -> dict:
        """The calls of a step that compile, in parts that can be compiled apart
        (precompile.py): name -> a call as the step makes it. Run on a scratch() copy.
        The phased step's two pair-force passes are one function compiled twice (one
        cache index), so they stay one part."""
        run = self.scheme.run(self.phased)
        st = Step(lambda a2, v2: 0.0)
        units = {"cells": self.sort_cells, "reorder": self.reorder, "search": self.search}
        for name in self.phases:
            if name == "lists":
                continue
            if name in ("pressure_force", "viscosity_force"):
                units["pair_forces"] = lambda: [run[k](self, st) for k in
                                                ("pressure_force", "viscosity_force")]
            else:
                units[name] = functools.partial(run[name], self, st)
        return units

    # -- state -----------------------------------------------------------------------
    def add_particles(self, pos, vel, first_id: int) -> int:
        k = pos.shape[1]
        if self.n + k > self.capacity:
            k = self.capacity - self.n
        s = slice(self.n, self.n + k)
        self.pos[:, s] = pos[:, :k]
        self.vel[:, s] = vel[:, :k]
        self.ids[s] = np.arange(first_id, first_id + k)
        self.rho[s] = self.prm[L.RHO0]  # (the continuity equation's start for them)
        self.need[s] = self.need_hint
        self.n += k
        if k:
            self.stale = True
            self.moved2 = math.inf
        return k

    def bytes_allocated(self) -> int:
        arrays = [self.ids, self.cell, self.perm, self.need, self.reg, *self.particles,
                  *self.lists, *self.cells]
        return int(sum(a.nbytes for a in arrays))
