"""Where the runs go: Dask distributed. An embedded LocalCluster sized to the machine (the
default), an existing scheduler by address or scheduler file, or, for `sphsim bench
--accuracy` without either, this process (the calls one after another, as before).

Each call is one Dask task, submitted with no retries: Dask then runs a task again only
when its worker dies, and the study's tasks continue their own file when that happens
(task.py). A task that raises is recorded as failed, not retried.

Numba threads: a LocalCluster has `workers` processes of one Dask thread each (one run at
a time per process), each started with NUMBA_NUM_THREADS = `threads` in its environment
(the nanny sets it before the worker process starts, so numba's thread pool never grows
past it), and workers x threads <= the cores this process may use.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
import uuid
import warnings
from dataclasses import dataclass, field

from ..errors import InputError

GRACE = 30.0  # s a stopped study waits for its running tasks to close their files
POLL = 0.5  # s between progress updates while waiting for results
# set by the command's SIGINT / SIGTERM handler as well as raising KeyboardInterrupt: a
# KeyboardInterrupt that lands in a library's clean-up is lost, this is looked at every POLL
STOP = threading.Event()


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def plan(todo: int, workers: int | None = None, threads: int | None = None,
         cores: int | None = None) -> tuple[int, int]:
    """(workers, Numba threads per worker) for `todo` runs on this machine: by default one
    single-threaded worker per core (independent runs scale better than threads within a
    run), fewer with more threads each when there are fewer runs than cores. Refuses a
    choice that puts more Numba threads than cores on the machine."""
    cores = cores or usable_cores()
    todo = max(todo, 1)
    for name, v in (("--workers", workers), ("--threads", threads)):
        if v is not None and v < 1:
            raise InputError(f"{name} {v}: give 1 or more")
    if workers is None and threads is None:
        workers = min(cores, todo)
        threads = max(1, cores // workers)
    elif workers is None:
        workers = max(1, min(cores // threads, todo))
    elif threads is None:
        threads = max(1, cores // workers)
    if workers * threads > cores:
        raise InputError(f"{workers} workers x {threads} Numba threads = {workers * threads} "
                         f"threads on {cores} cores would oversubscribe them (each run's "
                         "parallel passes would wait for descheduled threads); lower --workers "
                         "or --threads")
    return workers, threads


@dataclass
class Cluster:
    """A Dask client and what it runs on; close() ends what this process started."""

    client: object
    cluster: object = None  # the LocalCluster we started, if any
    description: str = ""
    threads: int = 1  # Numba threads per run

    @property
    def dashboard(self) -> str:
        try:
            return str(self.client.dashboard_link)
        except Exception:  # noqa: BLE001 - no dashboard (bokeh missing) is not an error
            return ""

    def close(self) -> None:
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing a broken cluster must not hide why
                    pass


def _quiet_logs() -> None:
    # distributed logs every lost worker, restart and reschedule at WARNING; the study's
    # progress bar says what matters, and the rows say what happened to each run
    for name in ("distributed", "distributed.nanny", "distributed.scheduler",
                 "distributed.worker", "distributed.core", "tornado", "bokeh"):
        logging.getLogger(name).setLevel(logging.ERROR)


def local_cluster(workers: int, threads: int, dashboard: str | None = ":8787") -> Cluster:
    """A LocalCluster of `workers` processes x 1 Dask thread, NUMBA_NUM_THREADS = threads."""
    import dask
    from distributed import Client, LocalCluster

    _quiet_logs()
    env = {"NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1",
           # a cold start compiles in helper processes: no more of them than the worker's cores
           "SPHSIM_COMPILE_WORKERS": os.environ.get("SPHSIM_COMPILE_WORKERS", str(threads))}
    # a worker runs one run at a time, and the scheduler assigns it no more (no task waits
    # in a busy worker's queue while another worker is free, and "processing" is "running")
    cfg = {"distributed.scheduler.worker-saturation": 1.0,
           "distributed.worker.memory.target": False, "distributed.worker.memory.spill": False,
           "distributed.worker.memory.pause": False, "distributed.worker.memory.terminate": False}
    # Ctrl-C at a terminal goes to the whole process group: the workers must leave it to
    # this process, which stops the runs at a step's end (their files closed as interrupted)
    # instead of dying mid-frame. Python keeps an ignored SIGINT ignored in its children.
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        with dask.config.set(cfg), warnings.catch_warnings():
            # a busy port 8787 moves the dashboard to a free one: the address printed says so
            warnings.filterwarnings("ignore", message="Port .* is already in use")
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   env=env, memory_limit=0, silence_logs=logging.ERROR,
                                   dashboard_address=dashboard)
            client = Client(cluster)
    except (OSError, RuntimeError) as e:
        # (a worker process that cannot start: its spawn re-runs the main script, which a
        # script read from stdin lacks and a script without `if __name__ == "__main__":` loops)
        raise InputError(f"cannot start a local Dask cluster ({e}); from a Python script, run "
                         "the study under `if __name__ == \"__main__\":`, or pass a client") from None
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    return Cluster(client, cluster, f"local: {workers} worker{'s' if workers > 1 else ''} x "
                   f"{threads} Numba thread{'s' if threads > 1 else ''} on {usable_cores()} cores",
                   threads)


def connect(address: str | None = None, scheduler_file: str | None = None,
            threads: int = 1, timeout: float = 10.0) -> Cluster:
    """A client of an existing scheduler (tcp://HOST:8786, or its scheduler file)."""
    from distributed import Client

    _quiet_logs()
    what = address or f"the scheduler file {scheduler_file}"
    if scheduler_file and not os.path.isfile(scheduler_file):
        raise InputError(f"--scheduler-file {scheduler_file}: no such file; give the file "
                         "`dask scheduler --scheduler-file` wrote")
    try:
        client = Client(address, scheduler_file=scheduler_file, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as e:
        raise InputError(f"cannot reach the Dask scheduler at {what} within {timeout:g} s ({e}); "
                         "check the address and that the scheduler runs") from None
    info = client.scheduler_info()
    workers = info.get("workers", {})
    nthreads = sorted({w.get("nthreads", 1) for w in workers.values()})
    return Cluster(client, None, f"scheduler {client.scheduler.address}: {len(workers)} workers "
                   f"(Dask threads each: {','.join(map(str, nthreads)) or '-'}), {threads} Numba "
                   f"thread{'s' if threads > 1 else ''} per run", threads)


def check_workers(cluster: Cluster) -> None:
    """Refuse workers that run another sphsim than this one (their results and files would
    not be the ones this version writes)."""
    from ..version import __version__

    def version():
        import sphsim

        return sphsim.__version__

    try:
        got = cluster.client.run(version)
    except Exception as e:  # noqa: BLE001 - a worker without sphsim fails to import it
        raise InputError(f"the Dask workers cannot run sphsim ({type(e).__name__}: {e}); install "
                         "the same sphsim on every worker") from None
    bad = {w: v for w, v in got.items() if v != __version__}
    if bad:
        w, v = next(iter(bad.items()))
        raise InputError(f"worker {w} runs sphsim {v}, this is {__version__}; install the same "
                         f"version on every worker ({len(bad)} of {len(got)} differ)")


@dataclass
class Tally:
    total: int
    done: int = 0
    unstable: int = 0
    failed: int = 0
    running: int = 0
    started: float = field(default_factory=time.perf_counter)


class ProgressBar:
    """The study's bar on stderr: runs done, unstable, failed, running, time left."""

    def __init__(self, total: int, enabled: bool):
        self.tally = Tally(total)
        self.bar = None
        if enabled and total:
            import sys

            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="run", file=sys.stderr, dynamic_ncols=True,
                            desc="sweep", bar_format="{l_bar}{bar}| {n}/{total} runs "
                            "[{elapsed}<{remaining}{postfix}]")
            self.refresh()

    def result(self, status: str) -> None:
        t = self.tally
        if status in ("pending", "interrupted"):  # a stopped study's: neither done nor failed
            self.refresh()
            return
        if status == "complete":
            t.done += 1
        elif status == "unstable":
            t.unstable += 1
        else:
            t.failed += 1
        if self.bar is not None:
            self.bar.update(1)
        self.refresh()

    def refresh(self, running: int | None = None) -> None:
        t = self.tally
        if running is not None:
            t.running = running
        text = f"done {t.done}, unstable {t.unstable}, failed {t.failed}, running {t.running}"
        if self.bar is not None and text != self.bar.postfix:
            self.bar.set_postfix_str(text, refresh=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _executing_keys(dask_scheduler=None, keys=()):
    """On the scheduler: which of `keys` its workers report executing (their heartbeats),
    not only assigned (a small study's tasks are all assigned at once, queued in the
    workers)."""
    keys = set(keys)
    return [ts.key for ws in dask_scheduler.workers.values() for ts in ws.executing
            if ts.key in keys]


def _running(client, keys: set) -> int:
    try:
        return len(client.run_on_scheduler(_executing_keys, keys=list(keys)))
    except Exception:  # noqa: BLE001 - a count for the bar only
        return 0


def execute(cluster: Cluster | None, fn, items: list, on_result, progress=None,
            prefix: str = "sphsim-run", stop_key: str = "stop") -> None:
    """Call fn(item) for every item, as one Dask task each (in this process when cluster is
    None), and on_result(i, result, error) as each ends (error: the exception, or None).

    Ctrl-C (KeyboardInterrupt) marks the stop name each item carries under stop_key (items
    that are dicts get it) as stopped in every worker (task.mark_stopped), waits up to GRACE
    s for the tasks to return (running runs close their files, queued ones return at once),
    reports them, cancels the rest and re-raises."""
    if cluster is None:
        for i, item in enumerate(items):
            try:
                res, err = fn(item), None
            except Exception as e:  # noqa: BLE001 - reported as the call's error
                res, err = None, e
            on_result(i, res, err)
        return
    from distributed import wait

    from .task import mark_stopped

    client = cluster.client
    stop_name = f"{prefix}-stop-{uuid.uuid4().hex[:8]}"
    if items and isinstance(items[0], dict):
        items = [dict(it, **{stop_key: stop_name}) for it in items]
    tag = uuid.uuid4().hex[:6]  # a key of its own per submission: the scheduler may still
    futures = [client.submit(fn, it, key=f"{prefix}-{i}-{tag}", pure=False, retries=0)
               for i, it in enumerate(items)]  # know an earlier study's
    index = {f.key: i for i, f in enumerate(futures)}
    keys = set(index)
    pending = set(futures)

    def collect(done):
        for f in done:
            keys.discard(f.key)
            try:
                res, err = f.result(), None
            except Exception as e:  # noqa: BLE001 - a failed task (KilledWorker, a bug)
                res, err = None, e
            on_result(index[f.key], res, err)
            f.release()

    try:
        while pending:
            if STOP.is_set():
                raise KeyboardInterrupt
            try:
                res = wait(list(pending), timeout=POLL, return_when="FIRST_COMPLETED")
                done, pending = set(res.done), set(res.not_done)
            except TimeoutError:
                done = set()
            collect(done)
            if progress is not None:
                progress.refresh(_running(client, keys))
    except KeyboardInterrupt:
        # tasks that start from now on return at once (task.run_one looks at the flag), the
        # running ones at the end of their step, their files closed as interrupted
        client.run(mark_stopped, stop_name, on_error="ignore")
        # what has not started is dropped now (a worker that joined since, a restarted one,
        # has not been told); what runs is waited for
        try:
            running = set(client.run_on_scheduler(_executing_keys, keys=list(keys)))
        except Exception:  # noqa: BLE001 - then every task is waited for
            running = set(keys)
        idle = [f for f in pending if f.key not in running]
        client.cancel(idle)
        pending -= set(idle)
        if progress is not None:
            progress.refresh(len(running))
        deadline = time.monotonic() + GRACE
        try:
            while pending and time.monotonic() < deadline:
                try:
                    res = wait(list(pending), timeout=POLL, return_when="FIRST_COMPLETED")
                    done, pending = set(res.done), set(res.not_done)
                except TimeoutError:
                    done = set()
                collect(done)
        except KeyboardInterrupt:
            pass  # a second Ctrl-C: leave now (the files resume from their checkpoints)
        client.cancel(list(pending))
        raise


def seconds(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.1f} s" if x < 120 else f"{x / 60:.1f} min"
