"""One run on several MPI ranks (`mpiexec -n N python -m sphsim run SCENE.toml`): the domain
cut into slabs along its longest axis, each rank stepping its own particles plus a halo of
copies from its neighbours (domain.py), frames gathered to rank 0 (rank.py). A serial run
never imports mpi4py: `world()` looks at the launcher's environment first.
"""

from __future__ import annotations

import os

# what MPI launchers set in each rank's environment (MPICH/hydra, Open MPI, Slurm's PMI)
SIZE_VARIABLES = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_SIZE")


def launched_size() -> int:
    """The rank count the launcher announces (1 when none did)."""
    for name in SIZE_VARIABLES:
        try:
            return max(1, int(os.environ[name]))
        except (KeyError, ValueError):
            continue
    return 1


def world():
    """MPI's world communicator when this process is one of several ranks, else None
    (mpi4py imported only then)."""
    if launched_size() <= 1:
        return None
    from ..errors import InputError

    try:
        from mpi4py import MPI
    except ImportError as e:
        raise InputError(f"launched on {launched_size()} MPI ranks but mpi4py cannot be "
                         f"imported ({e}); install it with: pip install 'sphsim[mpi]'") from None
    comm = MPI.COMM_WORLD
    if comm.Get_size() <= 1:
        return None
    _abort_on_crash(comm)
    return comm


def _abort_on_crash(comm) -> None:
    """An exception no command catches, on one rank, would leave the others waiting in
    their next exchange for ever: print it, then abort every rank."""
    import sys

    hook = sys.excepthook

    def abort(*exc):
        hook(*exc)
        sys.stderr.flush()
        comm.Abort(1)

    sys.excepthook = abort
