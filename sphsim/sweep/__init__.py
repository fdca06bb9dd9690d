"""Parameter studies on Dask distributed: `sphsim sweep STUDY.toml` and `sphsim.sweep()`.

    import sphsim
    rows = sphsim.sweep("study.toml")                 # an embedded LocalCluster
    rows = sphsim.sweep("study.toml", client=client)  # an existing distributed.Client

The parts, along the data: study.py (the sweep file -> validated runs, hashes, file
names), driver.py (what the folder holds, the rest as tasks, the table), engine.py (the
Dask cluster, submission, progress, Ctrl-C), task.py (one run on a worker, resumed from its
own file when a worker died), metrics.py (a run's metrics from its file), table.py (CSV and
JSON), report.py (a metric against an axis), command.py (the command line). docs/sweep.md.
"""

from __future__ import annotations

import sys
import types


def sweep(study, client=None, *, folder=None, workers: int | None = None,
          threads: int | None = None, progress: bool = False) -> list[dict]:
    """Run a parameter study; returns its table, one dict per run (the columns of
    sphsim.sweep.table; also written to the study folder's study.csv and study.json).

    study: a sweep file's path, or its tables as a dict ({"study": {"scene": ...},
    "axes": {...}}; paths in it are relative to the working folder). client: a
    distributed.Client to run on (threads: Numba threads per run, default the study's or
    1); None starts a LocalCluster for the call, sized to this machine (workers x threads
    at most the cores). Finished runs in the folder are skipped, interrupted ones resumed.
    Raises SceneError / InputError on a bad study (before any run starts)."""
    from .driver import run_study
    from .engine import Cluster
    from .study import load_study

    st = load_study(study, folder)
    cluster = None
    if client is not None:
        cluster = Cluster(client, None, "the given client", threads or st.threads or 1)
    return run_study(st, cluster, workers=workers,
                     threads=threads if client is None else cluster.threads, progress=progress)


class _CallableModule(types.ModuleType):
    """`sphsim.sweep` is both this package and the API function: once the package is
    imported, Python makes the attribute sphsim.sweep the module, so the module itself is
    made callable (sphsim.sweep(study) calls sweep)."""

    def __call__(self, study, client=None, **kwargs):
        return sweep(study, client, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
