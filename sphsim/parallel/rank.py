"""One run on several MPI ranks: a Simulation whose stepper holds this rank's slab
(domain.py), whose global quantities are reduced over the ranks, and whose frames are
gathered to rank 0, which alone writes the one HDF5 file, laid out as a serial run's
(particles sorted by id: a reader cannot tell how many ranks wrote it).

Every rank runs the same loop (Simulation.run) and takes the same steps: the time step,
the watch, the energy and the stop request are reduced, so a blow-up found on one rank or
a Ctrl-C reaching one rank stops all of them at the same step.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ..errors import InputError, OutputError, SphsimError
from ..physics.energy import energy
from ..solver import layout as L
from ..solver.simulation import Simulation
from .domain import RankStepper, Slabs, split_axis


def refuse(scene, size: int) -> None:
    """What a run on ranks cannot do yet, as bad input."""
    # (written beside the ranks, not yet for them: each needs its own exchange)
    if scene.probes or scene.gauges or scene.forces:
        raise InputError(f"{scene.source}: probes, gauges and wall forces do not run on MPI ranks "
                         "yet; run the scene without mpiexec, or without its [[probe]], [[gauge]] "
                         "and [[force]] tables")
    if scene["density.method"] != "summation":
        raise InputError(f"{scene.source}: density.method = '{scene['density.method']}' does not "
                         "run on MPI ranks yet (the halo's densities would be integrated from "
                         "partial sums); use density.method = 'summation' or run without mpiexec")
    if scene["solver.scheme"] != "wcsph":  # (its solves would need a halo exchange an iteration)
        raise InputError(f"{scene.source}: solver.scheme = '{scene['solver.scheme']}' does not run "
                         "on MPI ranks yet (WCSPH does); run it without mpiexec")
    periodic = [bool(x) for x in L.choices_from_scene(scene).periodic]
    if split_axis(scene["domain.lo"], scene["domain.hi"], periodic) is None:
        raise InputError(f"{scene.source}: every axis is periodic, so the domain cannot be cut "
                         "into slabs; run it without mpiexec or make one axis walled")


def same_code(comm) -> None:
    """Every rank must run the same sphsim: its version and its kernel sources (the hash
    that names the compile cache, jit.cache_dir)."""
    import os

    from ..jit import cache_dir
    from ..version import __version__

    every = comm.allgather((__version__, os.path.basename(cache_dir())))
    if len(set(every)) > 1:
        which = ", ".join(f"rank {r}: {v} ({h})" for r, (v, h) in enumerate(every))
        raise InputError(f"the MPI ranks run different sphsim code ({which}); install the same "
                         "sphsim on every machine")


class RankSimulation(Simulation):
    def __init__(self, scene, comm):
        self.comm = comm
        self.rank, self.size = comm.Get_rank(), comm.Get_size()
        refuse(scene, self.size)
        same_code(comm)
        self._gathered = None  # rank 0, while a frame is written: the fields sorted by id
        self._pending = None  # rank 0: a checkpoint read by --resume, until distribute()
        super().__init__(scene)
        self.n_global = int(comm.allreduce(self.stepper.n_own))
        if self.n_global < self.size:
            raise InputError(f"{scene.source}: {self.n_global} particles cannot be split over "
                             f"{self.size} ranks; use fewer ranks (mpiexec -n) or a finer "
                             "fluid.spacing")
        # rank 0 compiles (or loads) the passes first, so the ranks do not compile the same
        # cache entries at once
        if self.rank == 0:
            self.stepper.prepare()
        comm.Barrier()
        if self.rank:
            self.stepper.prepare()

    def _make_stepper(self, pos, vel, cap, hint, obst, phased):
        sc = self.scene
        axis = split_axis(sc["domain.lo"], sc["domain.hi"], self.choices.periodic)
        slabs = Slabs(self.comm, sc["domain.lo"], sc["domain.hi"], axis, float(self.prm[L.HC]))
        return RankStepper(slabs, self.choices, self.prm, pos, vel, np.arange(pos.shape[1]),
                           hint, obst)

    @property
    def n(self) -> int:
        return self.n_global

    def field(self, name: str) -> np.ndarray:
        if self._gathered is not None:
            return self._gathered[name]
        s = self.stepper
        return {"position": lambda: s.own(s.pos).T, "velocity": lambda: s.own(s.vel).T,
                "density": lambda: s.own(s.rho), "pressure": lambda: s.own(s.prs),
                "id": lambda: s.own(s.ids)}[name]()

    # -- collective: every rank calls these at the same step ---------------------
    def _gather(self) -> None:
        """The own particles of every rank to rank 0, sorted by id."""
        s = self.stepper
        mine = (s.own(s.pos), s.own(s.vel), s.own(s.rho), s.own(s.prs), s.own(s.ids))
        parts = self.comm.gather(mine, root=0)
        if self.rank:
            return
        pos, vel = (np.concatenate([p[k] for p in parts], axis=1) for k in (0, 1))
        rho, prs, ids = (np.concatenate([p[k] for p in parts]) for k in (2, 3, 4))
        o = np.argsort(ids, kind="stable")
        self._gathered = dict(position=pos[:, o].T, velocity=vel[:, o].T, density=rho[o],
                              pressure=prs[o], id=ids[o], pos=pos[:, o], vel=vel[:, o])

    def _frame(self, writer, failed: bool = False) -> None:
        self._gather()
        err = None
        try:
            if self.rank == 0:
                super()._frame(writer, failed)
            else:
                super()._frame(None, failed)
        except OutputError as e:
            err = str(e)
        finally:
            self._gathered = None
        err = self.comm.bcast(err, root=0)
        if err is not None:
            raise OutputError(err)

    def get_state(self) -> dict:
        g = self._gathered
        if g is None:
            raise RuntimeError("get_state on ranks is only defined while a frame is written")
        meta = [self.time, self.steps, self.n_global, self.frames, self.next_frame, self.next_id]
        for e in self.emitters:
            meta += e.get_state()
        return dict(pos=g["pos"], vel=g["vel"], ids=g["id"], meta=np.array(meta, np.float64))

    def set_state(self, st: dict) -> None:
        """(rank 0, from --resume) the clock now (resume() reads it), the particles when
        distribute() hands them to every rank."""
        self._pending = st
        self._set_meta(st["meta"])

    def _set_meta(self, meta) -> None:
        self.time, self.steps, self.frames = float(meta[0]), int(meta[1]), int(meta[3])
        self.next_frame, self.next_id = float(meta[4]), int(meta[5])
        self._energy = None  # the energy watch takes its reference anew
        for k, e in enumerate(self.emitters):
            e.set_state(meta[6 + 2 * k: 8 + 2 * k])

    def emit(self) -> None:
        """Every rank runs the emitters alike (the same layers, ids and energy brought in);
        each keeps the particles in its slab, and all rebuild at the next step."""
        s = self.stepper
        for e in self.emitters:
            for pos, vel in e.due(self.time):
                k = pos.shape[1]
                mine = np.flatnonzero(s.slabs.owner(pos[s.slabs.axis]) == self.rank)
                s.add_own(pos[:, mine], vel[:, mine], self.next_id + mine)
                s.stale = True
                self.next_id += k
                self.n_global += k
                self._energy_in += self.brought_in(pos, vel)

    def distribute(self) -> None:
        """After --resume on rank 0: every rank takes its slab of the checkpoint (any rank
        count may continue any file)."""
        st = self.comm.bcast(self._pending, root=0)
        self._pending = None
        meta = st["meta"]
        s = self.stepper
        x = st["pos"][s.slabs.axis]
        s.slabs.balance(x, reduce=False)
        me = np.flatnonzero(s.slabs.owner(x) == self.rank)
        s.load_own(st["pos"][:, me], st["vel"][:, me], st["ids"][me])
        self.n_global = int(st["ids"].size)
        self._set_meta(meta)

    def energy(self) -> float:
        if self._eos is None:
            from ..physics.energy import eos_of

            self._eos = eos_of(self.scene)
        s, sc = self.stepper, self.scene
        e = energy(s.own(s.pos).T, s.own(s.vel).T, s.own(s.rho), sc["fluid.mass"],
                   sc["gravity.g"], sc["domain.lo"], self._eos)["total"]
        return float(self.comm.allreduce(e))

    def momentum(self) -> np.ndarray:
        """The total momentum [kg m/s] over all ranks."""
        s = self.stepper
        return self.comm.allreduce(self.scene["fluid.mass"] * s.own(s.vel).sum(axis=1))

    def _diagnose(self, nbad: int) -> dict:
        """The watch's message from the flagged particles of every rank."""
        s = self.stepper
        own = s.own_idx
        bad = own[s.flags[own] != 0]
        mine = (s.flags[bad], s.ids[bad], s.vel[:, bad])
        every = self.comm.allgather(mine)
        flags = np.concatenate([e[0] for e in every])
        ids = np.concatenate([e[1] for e in every])
        vel = np.concatenate([e[2] for e in every], axis=1)
        o = np.argsort(ids, kind="stable")
        # the serial diagnosis reads a stepper: one holding the flagged particles first
        k, n = o.size, self.n_global
        f = SimpleNamespace(n=n, flags=np.zeros(n, np.uint8), ids=np.zeros(n, np.int64),
                            vel=np.zeros((self.dim, n), vel.dtype))
        f.flags[:k], f.ids[:k], f.vel[:, :k] = flags[o], ids[o], vel[:, o]
        real, self.stepper = self.stepper, f
        try:
            return super()._diagnose(nbad)
        finally:
            self.stepper = real

    def summary(self) -> dict:
        d = super().summary()
        s = self.stepper
        own = s.own_idx
        rho0 = self.scene["fluid.rest_density"]
        ratio = s.rho[own] / rho0
        nb = (s.neighbour_counts() - 1)[own]
        c = self.comm
        stats = c.allgather((ratio.sum(), ratio.min(initial=np.inf), ratio.max(initial=-np.inf),
                             nb.sum(), nb.max(initial=0), s.capacity, s.bytes_allocated()))
        n = self.n_global
        per = d["output_bytes"] / max(d["frames"] * (s.n + s.capacity) / 2, 1)  # a particle's
        d.update(output_bytes=int(d["frames"] * n * per), particles=n,
                 capacity=sum(x[5] for x in stats),
                 density_ratio=(sum(x[0] for x in stats) / n, min(x[1] for x in stats),
                                max(x[2] for x in stats)),
                 mean_neighbours=float(sum(x[3] for x in stats) / n),
                 max_neighbours=int(max(x[4] for x in stats)),
                 memory_bytes=int(sum(x[6] for x in stats)), ranks=self.size)
        return d

    def run(self, writer=None, progress=None, max_steps=None, poll=None) -> None:
        from mpi4py import MPI

        stop = np.zeros(1, np.int64)

        def collective_poll():
            stop[0] = 0
            if poll is not None:
                try:
                    poll()
                except KeyboardInterrupt:
                    stop[0] = 1
            self.comm.Allreduce(MPI.IN_PLACE, stop, op=MPI.MAX)
            if stop[0]:
                raise KeyboardInterrupt

        super().run(writer, progress if self.rank == 0 else None, max_steps, collective_poll)


class NullWriter:
    """The writer of the ranks other than 0: rank 0 writes the file."""

    close_failed = False

    def close(self, *args, **kwargs) -> None:
        pass


def open_output(sim: RankSimulation, open_writer, resuming: bool):
    """Rank 0 opens the file (open_writer()), the other ranks a NullWriter; an error on
    rank 0 stops every rank (rank 0 says it once). With --resume every rank then takes its
    part of the checkpoint."""
    err = None
    writer = NullWriter()
    if sim.rank == 0:
        try:
            writer = open_writer()
        except SphsimError as e:
            err = e
    code = sim.comm.bcast(None if err is None else err.exit_code, root=0)
    if err is not None:
        raise err
    if code is not None:
        raise SystemExit(code)
    if resuming:
        sim.distribute()
    return writer


def default_threads(comm) -> int:
    """Numba threads per rank when --threads is not given: the cores shared among the
    ranks on this machine."""
    import os

    from mpi4py import MPI

    local = comm.Split_type(MPI.COMM_TYPE_SHARED).Get_size()
    return max(1, (os.cpu_count() or 1) // local)


__all__ = ["RankSimulation", "NullWriter", "open_output", "default_threads"]
