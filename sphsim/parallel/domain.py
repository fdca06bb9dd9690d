"""Domain decomposition: slabs along one axis, a rank's particles and its halo.

Each rank owns the particles whose coordinate along the split axis lies in its slab
[edges[r], edges[r + 1]) and steps them with sphsim's own compiled passes (a RankStepper
is a Stepper): its arrays hold its own particles and a halo, copies of the other ranks'
particles within the list cutoff (1 + skin) h of its slab. A pair the lists hold has both
particles there, so the density and the forces of the rank's own particles are the serial
ones; the halo's own sums are incomplete and are overwritten by their owners' values.

At a list build (when any rank's lists may miss a pair: the skin test on the displacements
of all ranks) the slabs are rebalanced by particle count (a histogram of the coordinates,
summed over the ranks), particles migrate to the rank that owns them now, the halo is made
anew and the lists are built. Every step then refreshes the halo twice: positions and
velocities before the density, the densities, pressures and packed rows (what a neighbour
reads) after it. The time step (the largest |a| and |v| of the own particles), the skin
test and the watch's count are reduced over all ranks, so every rank takes the same steps
and rebuilds at the same steps.

The split axis is the longest of the domain's non-periodic axes: a periodic axis would
wrap the first slab's halo to the last (refused if every axis is periodic). Walls (mirror
ghosts included: a ghost of a listed particle mirrored across a wall along another axis is
no nearer in the split coordinate) and obstacles act on each particle alone and need nothing;
emitted particles join the rank whose slab they appear in (rank.py).
"""

from __future__ import annotations

import time

import numpy as np
from numba import prange

from ..jit import jit, pjit
from ..solver import layout as L
from ..solver import wcsph
from ..solver.stepper import Stepper

HIST_BINS = 4096  # bins of the balancing histogram along the split axis (per slab ~ bins / ranks)
ROOM = 1.3  # a rank's arrays are allocated with this room over its particles and halo


def split_axis(lo, hi, periodic) -> int | None:
    """The longest non-periodic axis (None if all are periodic)."""
    free = [a for a in range(len(lo)) if not periodic[a]]
    if not free:
        return None
    return max(free, key=lambda a: hi[a] - lo[a])


def cut(hist: np.ndarray, lo: float, hi: float, parts: int) -> np.ndarray:
    """Slab edges (parts + 1, the outer two infinite) placing about the same count in each
    slab: edge k at the first bin boundary where the cumulative count reaches k/parts."""
    total = int(hist.sum())
    cum = np.cumsum(hist)
    bounds = np.linspace(lo, hi, hist.size + 1)
    edges = np.empty(parts + 1)
    edges[0], edges[-1] = -np.inf, np.inf
    for k in range(1, parts):
        b = int(np.searchsorted(cum, k * total / parts, side="left"))
        edges[k] = bounds[min(b + 1, hist.size)]
    return np.maximum.accumulate(edges)


class Slabs:
    """The decomposition: the communicator, the split axis, the slab edges."""

    def __init__(self, comm, lo, hi, axis: int, reach: float):
        self.comm, self.rank, self.size = comm, comm.Get_rank(), comm.Get_size()
        self.axis, self.reach = axis, float(reach)
        self.lo, self.hi = float(lo[axis]), float(hi[axis])
        self.edges = np.full(self.size + 1, np.inf)
        self.edges[0] = -np.inf

    def balance(self, x: np.ndarray, reduce: bool = True) -> np.ndarray:
        """Set the edges from the coordinates x along the axis (this rank's own particles,
        summed over the ranks; reduce=False: x is every particle, on every rank)."""
        from mpi4py import MPI

        hist = np.histogram(np.clip(x, self.lo, self.hi), bins=HIST_BINS,
                            range=(self.lo, self.hi))[0].astype(np.int64)
        if reduce:
            self.comm.Allreduce(MPI.IN_PLACE, hist, op=MPI.SUM)
        self.edges = cut(hist, self.lo, self.hi, self.size)
        return self.edges

    def owner(self, x: np.ndarray) -> np.ndarray:
        """The rank owning each coordinate."""
        return np.searchsorted(self.edges[1:-1], x, side="right")

    def near(self, x: np.ndarray, q: int) -> np.ndarray:
        """Indices (ascending) of coordinates within the list cutoff of rank q's slab."""
        r = self.reach * (1 + 1e-9)
        return np.flatnonzero((x >= self.edges[q] - r) & (x < self.edges[q + 1] + r))


# -- the halo's per-step exchange: packing and unpacking rows (compiled, no allocation) ----

@pjit
def pack_motion(pos, vel, idx, buf):
    dim = pos.shape[0]
    for k in prange(idx.size):
        i = idx[k]
        for a in range(dim):
            buf[k, a] = pos[a, i]
            buf[k, dim + a] = vel[a, i]


@pjit
def unpack_motion(buf, idx, pos, vel, packed):
    dim = pos.shape[0]
    for k in prange(idx.size):
        i = idx[k]
        for a in range(dim):
            pos[a, i] = buf[k, a]
            vel[a, i] = buf[k, dim + a]
            packed[i, a] = buf[k, a]  # (the list density reads positions there)


@pjit
def pack_density(packed, rho, prs, idx, buf):
    w = packed.shape[1]
    for k in prange(idx.size):
        i = idx[k]
        for c in range(w):
            buf[k, c] = packed[i, c]
        buf[k, w] = rho[i]
        buf[k, w + 1] = prs[i]


@pjit
def unpack_density(buf, idx, packed, rho, prs):
    w = packed.shape[1]
    for k in prange(idx.size):
        i = idx[k]
        for c in range(w):
            packed[i, c] = buf[k, c]
        rho[i] = buf[k, w]
        prs[i] = buf[k, w + 1]


@jit
def own_maxima(acc, vel, idx):
    """The largest |a|^2 and |v|^2 over the own particles (the time step's; the halo's
    accelerations are incomplete)."""
    dim = vel.shape[0]
    amax = 0.0
    vmax = 0.0
    for k in range(idx.size):
        i = idx[k]
        a2 = acc[i, 0] * acc[i, 0] + acc[i, 1] * acc[i, 1]
        v2 = vel[0, i] * vel[0, i] + vel[1, i] * vel[1, i]
        if dim == 3:
            a2 += acc[i, 2] * acc[i, 2]
            v2 += vel[2, i] * vel[2, i]
        amax = max(amax, a2)
        vmax = max(vmax, v2)
    return amax, vmax


class RankStepper(Stepper):
    """A rank's stepper: its own particles and its halo in one Stepper's arrays, with the
    halo's exchanges and the reductions as units of the step (halo, lists, density, halo,
    forces, update); the "halo" unit times the per-step refreshes, "lists" the builds with
    their migration and halo making."""

    def __init__(self, slabs: Slabs, ch, prm, pos, vel, ids, hint, obstacles):
        self.slabs = slabs
        self._hint, self._obstacles = hint, obstacles
        self.exchange_time = 0.0  # s in migrations and halo making (within "lists")
        self.bytes_sent = 0  # bytes this rank sent: per-step refreshes
        self.bytes_built = 0  # ... and at builds (migration, new halo)
        self.refreshes = 0
        self.grows = 0  # times the arrays were reallocated for more particles
        self._reduce = np.zeros(8)  # the reductions' values (a step allocates nothing)
        self.time_waits = False  # time a barrier before each refresh (wait_time)
        self.wait_time = 0.0
        x = pos[slabs.axis]
        slabs.balance(x, reduce=False)  # every rank has every initial particle
        me = np.flatnonzero(slabs.owner(x) == slabs.rank)
        halo = sum(slabs.near(x[slabs.owner(x) == q], slabs.rank).size
                   for q in range(slabs.size) if q != slabs.rank)
        cap = max(int(ROOM * (me.size + halo)), 64)
        super().__init__(ch, prm, pos[:, me], vel[:, me], ids[me], cap, hint, obstacles)
        self._rank_units()
        self._own(me.size)

    def _rank_units(self):
        self.phases = ("halo", "lists", "density", "forces", "update")
        self.phase_time = dict.fromkeys(self.phases, 0.0)
        self._units = [("halo", _refresh_motion), ("lists", _lists),
                       ("density", wcsph.density_and_pressure), ("halo", _refresh_density),
                       ("forces", _forces), ("update", wcsph.update_walls_watch)]

    def _own(self, n_own: int):
        """The first n_own particles are this rank's and there is no halo (a state set from
        outside); the next step builds."""
        self.n = self.n_own = n_own
        self.own_idx = np.arange(n_own, dtype=np.int64)
        self.halo_idx = np.zeros(0, np.int64)
        self.send_idx = np.zeros(0, np.int64)
        self.send_counts = np.zeros(self.slabs.size, np.int64)
        self.recv_counts = np.zeros(self.slabs.size, np.int64)
        self._buffers()
        self.stale = True

    def load_own(self, pos, vel, ids):
        """Set this rank's particles (no halo); the next step migrates and builds."""
        k = pos.shape[1]
        if k > self.capacity:
            self._grow(k)
        self.pos[:, :k], self.vel[:, :k], self.ids[:k] = pos, vel, ids
        self.need[:k] = self.need_hint
        self._own(k)

    def add_own(self, pos, vel, ids) -> None:
        """Emitted particles in this rank's slab (after its own and halo: the next build,
        which every rank makes after an emission, sorts them in)."""
        k, n = ids.size, self.n
        if n + k > self.capacity:
            self._grow(n + k)
        self.pos[:, n:n + k], self.vel[:, n:n + k], self.ids[n:n + k] = pos, vel, ids
        self.need[n:n + k] = self.need_hint
        self.own_idx = np.concatenate([self.own_idx, np.arange(n, n + k)])
        self.n, self.n_own = n + k, self.n_own + k
        self.stale = True

    def own(self, arr: np.ndarray) -> np.ndarray:
        """The own particles' entries of a (..., capacity) array (a copy)."""
        return arr[..., self.own_idx]

    # -- the build: rebalance, migrate, make the halo, build the lists --------------
    def exchange(self):
        t0 = time.perf_counter()
        sl, comm = self.slabs, self.slabs.comm
        own = self.own_idx
        pos, vel, ids, need = self.pos[:, own], self.vel[:, own], self.ids[own], self.need[own]
        sl.balance(pos[sl.axis])
        dest = sl.owner(pos[sl.axis])
        parts = []
        for q in range(sl.size):
            m = np.flatnonzero(dest == q)
            parts.append((pos[:, m], vel[:, m], ids[m], need[m]))
        got = comm.alltoall(parts)
        sent = sum(p[0].nbytes + p[1].nbytes + p[2].nbytes + p[3].nbytes
                   for q, p in enumerate(parts) if q != sl.rank)
        pos = np.concatenate([g[0] for g in got], axis=1)
        vel = np.concatenate([g[1] for g in got], axis=1)
        ids = np.concatenate([g[2] for g in got])
        need = np.concatenate([g[3] for g in got])
        n_own = ids.size
        x = pos[sl.axis]
        sends = [sl.near(x, q) if q != sl.rank else np.zeros(0, np.int64)
                 for q in range(sl.size)]
        halo = comm.alltoall([(pos[:, s], vel[:, s], ids[s]) for s in sends])
        sent += sum(s.size * (2 * pos.shape[0] * pos.itemsize + 8) for s in sends)
        self.bytes_built += sent
        hpos = np.concatenate([h[0] for h in halo], axis=1)
        hvel = np.concatenate([h[1] for h in halo], axis=1)
        hids = np.concatenate([h[2] for h in halo])
        n = n_own + hids.size
        if n > self.capacity:
            self._grow(n)
        self.pos[:, :n_own], self.pos[:, n_own:n] = pos, hpos
        self.vel[:, :n_own], self.vel[:, n_own:n] = vel, hvel
        self.ids[:n_own], self.ids[n_own:n] = ids, hids
        self.need[:n_own] = need
        self.need[n_own:n] = self.need_hint
        self.n, self.n_own = n, n_own
        self.exchange_time += time.perf_counter() - t0
        self.build_lists()
        t0 = time.perf_counter()
        # the sort moved every particle: where each one went (perm: new -> old)
        inv = np.empty(n, np.int64)
        inv[self.perm[:n]] = np.arange(n)
        self.own_idx = np.sort(inv[:n_own])
        self.halo_idx = inv[n_own:n]
        self.send_idx = inv[np.concatenate(sends)] if sends else np.zeros(0, np.int64)
        self.send_counts = np.array([s.size for s in sends], np.int64)
        self.recv_counts = np.array([h[2].size for h in halo], np.int64)
        self._buffers()
        self.exchange_time += time.perf_counter() - t0

    def _grow(self, n: int):
        """Reallocate every array for n particles and room (a rank's count moves with the
        fluid); keeps the timings and the compiled passes."""
        self.grows += 1
        keep = (self.phase_time, self.builds, self.replans, self.compile_report)
        k = min(self.n, n)
        pos, vel, ids = self.pos[:, :k].copy(), self.vel[:, :k].copy(), self.ids[:k].copy()
        Stepper.__init__(self, self.ch, self.prm, pos, vel, ids, int(ROOM * n), self._hint,
                         self._obstacles)
        self._rank_units()
        self.phase_time, self.builds, self.replans, self.compile_report = keep

    def _buffers(self):
        """The refreshes' rows, allocated once per build: for each row width (motion 2 dim,
        density PACK + 2) the send and receive rows and their counts and offsets."""
        from mpi4py import MPI

        t = MPI._typedict[self.dtype.char]
        self.bufs = {}
        for w in (2 * self.ch.dim, L.PACK + 2):
            sc, rc = self.send_counts * w, self.recv_counts * w
            sd = np.concatenate([[0], np.cumsum(sc)[:-1]])
            rd = np.concatenate([[0], np.cumsum(rc)[:-1]])
            sb = np.zeros((self.send_idx.size, w), self.dtype)
            rb = np.zeros((self.halo_idx.size, w), self.dtype)
            self.bufs[w] = (sb, rb, [sb, (sc, sd), t], [rb, (rc, rd), t],
                            sb.nbytes - int(sc[self.slabs.rank]) * self.dtype.itemsize)

    def _alltoall(self, w: int):
        """Send the rows of width w packed in bufs[w][0], receive into bufs[w][1]."""
        sb, rb, smsg, rmsg, nbytes = self.bufs[w]
        if self.time_waits:  # (benchmarks: the wait for the slowest rank apart)
            t0 = time.perf_counter()
            self.slabs.comm.Barrier()
            self.wait_time += time.perf_counter() - t0
        self.slabs.comm.Alltoallv(smsg, rmsg)
        self.bytes_sent += nbytes
        self.refreshes += 1

    # -- the reductions -------------------------------------------------------------
    def global_maxima(self) -> tuple[float, float]:
        from mpi4py import MPI

        a2, v2 = own_maxima(self.particles.acc, self.vel, self.own_idx)
        buf = self._reduce[:2]
        buf[0], buf[1] = a2, v2
        self.slabs.comm.Allreduce(MPI.IN_PLACE, buf, op=MPI.MAX)
        return float(buf[0]), float(buf[1])

    def note_motion(self, result) -> int:
        """The skin test on every rank's displacements, and the watch's count of own
        particles flagged on any rank (the halo's flags come from incomplete forces)."""
        from mpi4py import MPI

        nbad, d2, l0, l1, l2, h0, h1, h2 = result
        if nbad:
            nbad = int(np.count_nonzero(self.flags[self.own_idx]))
        buf = self._reduce
        buf[:] = nbad, d2, -l0, -l1, -l2, h0, h1, h2
        if not np.isfinite(buf).all():  # (NaN: a blown-up position; MAX must see it)
            buf[~np.isfinite(buf)] = np.inf
        self.slabs.comm.Allreduce(MPI.IN_PLACE, buf, op=MPI.MAX)
        g = (int(buf[0]), buf[1], -buf[2], -buf[3], -buf[4], buf[5], buf[6], buf[7])
        return Stepper.note_motion(self, g)

    def neighbour_pass(self):
        if self.compile_report is None:
            self.prepare()
        self.exchange()
        wcsph.density_and_pressure(self, None)
        _refresh_density(self, None)


# -- the rank's units of a step (fn(stepper, step)) ---------------------------------

def _refresh_motion(s: RankStepper, st) -> None:
    """The halo's positions and velocities from their owners (not at a build: the
    migration brings them)."""
    if s.stale:
        return
    dim = s.ch.dim
    sb, rb = s.bufs[2 * dim][:2]
    pack_motion(s.pos, s.vel, s.send_idx, sb)
    s._alltoall(2 * dim)
    unpack_motion(rb, s.halo_idx, s.pos, s.vel, s.particles.packed)


def _refresh_density(s: RankStepper, st) -> None:
    """The halo's densities, pressures and packed rows from their owners."""
    P = s.particles
    sb, rb = s.bufs[L.PACK + 2][:2]
    pack_density(P.packed, P.density, P.pressure, s.send_idx, sb)
    s._alltoall(L.PACK + 2)
    unpack_density(rb, s.halo_idx, P.packed, P.density, P.pressure)


def _lists(s: RankStepper, st) -> None:
    st.build = s.stale
    if st.build:
        s.exchange()


def _forces(s: RankStepper, st) -> None:
    s.passes["forces"](s.particles, s.lists, s.n, s.prm, s.tmax)
    st.dt = st.dt_rule(*s.global_maxima())
