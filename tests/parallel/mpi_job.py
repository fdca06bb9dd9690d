"""Run a scene for a number of steps, serial or under mpiexec, and save the state sorted by
id (rank 0): python mpi_job.py SCENE STEPS OUT.npz [key=value ...]."""

import sys

import numpy as np

from sphsim.parallel import world
from sphsim.scene.loader import load_scene
from sphsim.solver.simulation import Simulation


def main():
    scene, steps, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    overrides = [a for a in sys.argv[4:] if not a.startswith("room=")]
    sc = load_scene(scene, overrides)
    comm = world()
    grows = 0
    if comm is None:
        sim = Simulation(sc)
    else:
        from sphsim.parallel import domain
        from sphsim.parallel.rank import RankSimulation

        for a in sys.argv[4:]:
            if a.startswith("room="):  # the arrays' room over the particles (domain.ROOM)
                domain.ROOM = float(a[5:])

        sim = RankSimulation(sc, comm)
    s = sim.stepper
    first = None
    for k in range(steps):
        sim.advance()
        if first is None:
            first = state(sim, comm)
    last = state(sim, comm)
    builds = s.builds
    if comm is not None:
        grows = comm.allreduce(sim.stepper.grows)
    if comm is None or comm.rank == 0:
        np.savez(out, time=sim.time, builds=builds, grows=grows,
                 **{f"first_{k}": v for k, v in first.items()},
                 **{k: v for k, v in last.items()})


def state(sim, comm):
    """Positions, velocities, ids sorted by id (every rank's own particles), and per id the
    rank that owns it."""
    s = sim.stepper
    if comm is None:
        n = s.n
        pos, vel, ids, rank = s.pos[:, :n], s.vel[:, :n], s.ids[:n], np.zeros(n, np.int64)
    else:
        parts = comm.gather((s.own(s.pos), s.own(s.vel), s.own(s.ids)), root=0)
        if comm.rank:
            return {}
        pos = np.concatenate([p[0] for p in parts], axis=1)
        vel = np.concatenate([p[1] for p in parts], axis=1)
        ids = np.concatenate([p[2] for p in parts])
        rank = np.concatenate([np.full(p[2].size, r) for r, p in enumerate(parts)])
    o = np.argsort(ids)
    return dict(pos=pos[:, o], vel=vel[:, o], ids=ids[o], rank=rank[o])


if __name__ == "__main__":
    main()
