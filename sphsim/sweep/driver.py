"""Running a study: which runs its folder already holds, the rest as Dask tasks, the table
kept up to date as they end.

The folder is the study's state. A run whose file is complete or unstable is skipped (an
unstable run is recorded, not retried); one left running or interrupted is resumed by its
task; one without a file starts. So the same command continues a stopped study, and a
changed axis value (a new hash, a new file) is a new run beside the old ones. One driver
at a time per folder (a lock file), so two invocations never write the same run.
"""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from ..errors import InputError
from . import engine, table
from .study import Study

LOCK = ".sweep.lock"


def state_of(path: Path) -> str:
    """new (no file), complete, unstable, partial (running or interrupted: to resume) or
    damaged (a file that cannot be read: left as it is)."""
    from ..io.reader import open_run

    if not path.exists():
        return "new"
    try:
        with open_run(path) as run:
            st = run.status_state
    except InputError:
        return "damaged"
    return st if st in ("complete", "unstable") else "partial"


def specs(study: Study, threads: int) -> list[dict]:
    """What a worker needs for each run (task.run_one): the scene as text, so workers need
    only sphsim, not the scene file."""
    probes = [dict(name=p.name, field=p.field, at=p.at, time=p.time) for p in study.probes]
    return [dict(source=study.scene_source, text=study.scene_text, overrides=r.overrides,
                 path=str(study.folder / r.file), threads=threads, stop=None,
                 metrics=study.metrics, probes=probes, hash=r.hash) for r in study.runs]


def base_row(study: Study, run) -> dict:
    row = dict(run=run.index, **run.values)
    if study.repeat:
        row["repeat"] = run.repeat
    row.update(file=run.file, hash=run.hash)
    return row


class FolderLock:
    """An exclusive lock on the study folder for this driver's lifetime (flock: released
    by the kernel if this process dies)."""

    def __init__(self, folder: Path):
        self.path = folder / LOCK
        self.fd = None

    def __enter__(self):
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            other = os.read(self.fd, 100).decode(errors="replace").strip() or "another process"
            os.close(self.fd)
            self.fd = None
            raise InputError(f"{self.path.parent}: another `sphsim sweep` is running on this "
                             f"study folder ({other}); wait for it, or stop it first") from None
        os.ftruncate(self.fd, 0)
        os.write(self.fd, f"pid {os.getpid()}".encode())
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            os.close(self.fd)  # (the file stays: removing it would race a new driver)
        return False


def rebuild_rows(study: Study) -> list[dict]:
    """Every run's row from its file alone (--report); runs without one are "pending"."""
    from .task import file_row

    out = []
    for run, spec in zip(study.runs, specs(study, 0)):
        row = base_row(study, run)
        path = study.folder / run.file
        row.update(file_row(path, spec) if path.exists() else dict(status="pending"))
        out.append(row)
    return out


def _failure(e: BaseException) -> str:
    name = type(e).__name__
    if name == "KilledWorker":
        return ("its worker died each time it ran it (distributed.scheduler.allowed-failures "
                f"times): {e}; the file, if any, resumes with the next invocation")
    return f"{name}: {e}"


def run_study(study: Study, cluster: engine.Cluster | None = None, workers: int | None = None,
              threads: int | None = None, progress: bool = False, log=None,
              dashboard: str | None = ":8787") -> list[dict]:
    """Run every run of `study` not yet finished in its folder; returns the table rows (also
    written to study.csv and study.json). cluster: run there (threads then per run, default
    the study's or 1); None: start a LocalCluster for this call (plan() sizes it). log(text)
    receives the lines the command prints. KeyboardInterrupt stops the runs at the end of a
    step (their files interrupted, resumable), writes the table and propagates."""
    from ..io.files import check_folder
    from .task import file_row

    log = log or (lambda s: None)
    check_folder(study.folder)
    with FolderLock(study.folder):
        states = [state_of(study.folder / r.file) for r in study.runs]
        damaged = [r.file for r, s in zip(study.runs, states) if s == "damaged"]
        if damaged:
            raise InputError(f"{study.folder / damaged[0]}: cannot be read as a sphsim file "
                             f"({len(damaged)} such); move it away and the run starts again")
        todo = [i for i, s in enumerate(states) if s in ("new", "partial")]
        if threads is None:
            threads = study.threads
        owned = cluster is None and bool(todo)
        if owned:
            w, threads = engine.plan(len(todo), workers, threads)
        elif threads is None:
            threads = cluster.threads if cluster is not None else 1
        run_specs = specs(study, threads)
        rows = [base_row(study, r) for r in study.runs]
        for i, s in enumerate(states):
            if s in ("complete", "unstable"):
                rows[i].update(file_row(study.folder / study.runs[i].file, run_specs[i]),
                               action="skipped")
            else:
                rows[i]["status"] = "pending"
        table.write(study, rows)
        if not todo:
            return rows
        if owned:
            cluster = engine.local_cluster(w, threads, dashboard)
        try:
            if owned:
                log(f"cluster    {cluster.description}")
            else:
                engine.check_workers(cluster)
                log(f"cluster    {cluster.description}")
            if cluster.dashboard:
                log(f"dashboard  {cluster.dashboard}")
            bar = engine.ProgressBar(len(todo), progress)
            last = [0.0]

            def on_result(k, res, err):
                i = todo[k]
                if err is not None:
                    path = study.folder / study.runs[i].file
                    if path.exists():
                        rows[i].update(file_row(path, run_specs[i]))
                    rows[i].update(status="failed", message=_failure(err))
                else:
                    rows[i].update(res)
                bar.result(rows[i].get("status", "failed"))
                now = time.monotonic()
                if now - last[0] > 1.0 or k == len(todo) - 1:  # (the table at most each second)
                    table.write(study, rows)
                    last[0] = now

            try:
                engine.execute(cluster, _task(), [run_specs[i] for i in todo], on_result, bar)
            finally:
                bar.close()
                table.write(study, rows)
        finally:
            if owned:
                cluster.close()
    return rows


def _task():
    from .task import run_one

    return run_one
