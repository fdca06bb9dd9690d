"""One run of a study, as a worker runs it: its scene to its own HDF5 file, the way `sphsim
run` does, and its row of the study table read back from that file.

A run is one call of run_one. Its file is the run's whole state, so the call is safe to
repeat anywhere the study folder is visible:
  - no file: a new run (Writer.create, which writes under a temporary name first);
  - a file that is complete or unstable: nothing to do, its row is read back;
  - a file left running or interrupted (a worker that died, a study stopped with Ctrl-C):
    the run continues from its last checkpoint (io.resume: bit for bit), after waiting for
    a writer on this machine that still runs; a file killed before its first frame holds
    nothing and is started again.
An unstable run is closed as unstable (exit 3 semantics: its file keeps every frame and the
failing state) and reported, not raised, so nothing retries it. Dask retries a call only when
its worker dies, and then this function resumes the file.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

from ..errors import InputError, OutputError, SphsimError, UnstableError

# numba's parallel passes belong to the process: two runs in threads of one worker (a worker
# started with more than one thread) would share, or with the workqueue layer break, them
_RUN_LOCK = threading.Lock()
WAIT_FOR_WRITER = 60.0  # s to wait for another live writer of the same file to stop


class Stopped(Exception):
    """The study was stopped (Ctrl-C in the command that submitted it)."""


# The studies stopped in this process: the driver, on Ctrl-C, runs mark_stopped on every
# worker (Client.run), so a run looks at a set in its own process after each step instead
# of asking the scheduler (1,600 runs asking twice a second would be 3,200 requests/s)
_STOPPED: set[str] = set()


def mark_stopped(name: str) -> None:
    _STOPPED.add(name)


class StopFlag:
    """poll() for Simulation.run: raises Stopped once the study named `name` is stopped."""

    def __init__(self, name: str | None):
        self.name = name

    def is_set(self) -> bool:
        return self.name is not None and self.name in _STOPPED

    def __call__(self) -> None:
        if self.is_set():
            raise Stopped()


def set_threads(threads: int) -> int:
    import numba

    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    return int(numba.get_num_threads())


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"pid {os.getpid()} on {socket.gethostname()}"


def _checkpoint(path: Path) -> int:
    """The file's current checkpoint slot (-1: none written yet, or unreadable)."""
    import h5py

    try:
        with h5py.File(path, "r", swmr=True) as f:
            return int(f["checkpoint/current"][()])
    except (OSError, KeyError, ValueError):
        return -1


def _open_for_resume(path: Path, sim):
    """A Writer continuing `path` (resume), once no live process on this machine writes it
    (a run Dask moved while its first worker still ends); None when the file holds no
    checkpoint yet (killed before its first frame: nothing to keep, start again)."""
    from ..io.reader import open_run
    from ..io.resume import resume
    from ..io.writer import live_writer

    t0 = time.monotonic()
    while True:
        with open_run(path) as run:
            pid = live_writer(str(run.status.get("message", ""))) if run.status_state == "running" else None
        if pid is None:
            break
        if time.monotonic() - t0 > WAIT_FOR_WRITER:
            raise InputError(f"{path}: process {pid} on this machine still writes it after "
                             f"{WAIT_FOR_WRITER:.0f} s; stop it, and the run resumes with the "
                             "next invocation")
        time.sleep(1.0)
    if _checkpoint(path) < 0:
        return None
    return resume(path, sim)


def run_one(spec: dict) -> dict:
    """Run (or continue, or find finished) one run of a study; returns its table row.

    spec: source, text, overrides (the scene as `sphsim run SOURCE --set ...` loads it),
    path (the run's file, absolute), threads, stop (the study's stop name, or None), metrics,
    probes (see study.py). The row: file_row's keys and action (ran, resumed, skipped),
    resumed_from_step, threads, worker, task_s (this call's wall time), start and end
    (time.time() at the call's start and end, for the benchmark's overhead figures)."""
    start = time.time()
    t0 = time.perf_counter()
    with _RUN_LOCK:
        stop = StopFlag(spec.get("stop"))
        if stop.is_set():  # queued when the study was stopped: leave it for the next one
            return dict(status="pending", action="not started", start=start, end=time.time())
        threads = set_threads(spec["threads"])
        path = Path(spec["path"])
        extra = dict(action="skipped", resumed_from_step=-1, threads=threads,
                     worker=_worker_name())
        try:
            status = _run(spec, path, extra, stop)
        except SphsimError as e:
            status = dict(status="error", message=str(e))
        row = file_row(path, spec) if path.exists() else dict(status="error")
        row.update({k: v for k, v in status.items() if v is not None})
        row.update(extra)
    row.update(task_s=time.perf_counter() - t0, start=start, end=time.time())
    return row


def _run(spec: dict, path: Path, extra: dict, stop: StopFlag) -> dict:
    from ..io.reader import open_run
    from ..io.writer import Writer
    from ..scene.loader import parse_scene
    from ..solver.simulation import Simulation

    writer = None
    if path.exists():
        with open_run(path) as run:
            state = run.status_state
        if state in ("complete", "unstable"):
            return {}
    sc = parse_scene(spec["text"], spec["source"], spec["overrides"])
    sim = Simulation(sc)
    if path.exists():
        writer = _open_for_resume(path, sim)
        if writer is not None:
            extra.update(action="resumed", resumed_from_step=sim.steps)
        else:
            sim = Simulation(sc)
    path.parent.mkdir(parents=True, exist_ok=True)  # a worker-local study folder
    if writer is None:
        writer = Writer.create(path, sim, overwrite=path.exists())
        extra["action"] = "ran"
    try:
        sim.run(writer, poll=stop)
    except UnstableError as e:
        writer.close("unstable", str(e), sim)
        return dict(status="unstable", message=str(e))
    except (Stopped, KeyboardInterrupt):
        writer.close("interrupted", f"the study was stopped at step {sim.steps}", sim)
        return dict(status="interrupted")
    except OutputError as e:
        writer.close()
        return dict(status="error", message=str(e))
    except BaseException:
        writer.close("error", "the run failed in its worker", sim)
        raise
    writer.close("complete", "", sim)
    return {}


# ---------------------------------------------------------------------------
# the row of a run, from its file


def file_row(path, spec: dict) -> dict:
    """The study-table row of a run, from its file alone (so --report can rebuild it):
    status (complete, unstable, interrupted, error; a file left "running" reads as
    interrupted), message, steps, frames, t_end [s], wall_s (the run's wall time [s] at its
    last frame, over all its pieces when resumed), particles (in the last frame), then the
    metrics (sweep.metrics) and probe values."""
    from ..io.reader import open_run
    from . import metrics

    try:
        with open_run(path) as run:
            st = run.status_state
            row = dict(status={"running": "interrupted"}.get(st, st),
                       message=str(run.status.get("message", "")) if st != "running" else "",
                       steps=int(run.steps[-1]) if run.n_frames else 0,
                       frames=run.n_frames,
                       t_end=float(run.times[-1]) if run.n_frames else 0.0,
                       wall_s=float(run.walls[-1]) if run.n_frames else 0.0,
                       particles=int(run.counts[-1]) if run.n_frames else 0)
            if st in ("complete", "unstable") and int(run.status.get("step", -1)) >= 0:
                row["steps"] = int(run.status["step"])
            if st == "complete" and run.n_frames:
                row.update(metrics.file_metrics(run, spec))
    except InputError as e:
        return dict(status="error", message=str(e))
    return row



# ---------------------------------------------------------------------------
# `sphsim bench --accuracy`'s calls


def reference_call(item: dict) -> dict:
    """One point of `sphsim bench --accuracy` as a task: accuracy.metrics.run_reference
    (problem, overrides, duration) with `threads` Numba threads (None: as they are), no file
    written. Adds call_s, the call's wall time [s]."""
    from ..accuracy.metrics import run_reference

    with _RUN_LOCK:
        if item.get("threads"):
            set_threads(item["threads"])
        t0 = time.perf_counter()
        res = run_reference(item["problem"], item["overrides"], item["duration"])
        res["call_s"] = time.perf_counter() - t0
    return res
