"""Side-by-side speed of sphsim at several git revisions, in one run.

    python benchmarks/compare_revisions.py REV [REV ...] [--particles 10000] [--steps 200]
        [--threads 2] [--rounds 3] [--warmup 20]
    python benchmarks/compare_revisions.py REV [REV ...] --start [--rounds 3]

Each revision is checked out into a temporary git worktree and the same
workload (the built-in dam break resized to --particles, warm JIT cache,
--steps timed steps after --warmup steps; the dam break starts at rest, so a
few hundred warm-up steps time the flowing state) runs in a fresh process per
revision, round-robin for --rounds rounds, so machine noise hits every
revision alike. Prints the median ms/step of each and its ratio to the first.
Used for the log in benchmarks/PERF_LOG.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WORKLOAD = r"""
import json, os, sys, time
import numba
from sphsim import load_scene, Simulation  # the public API: the same in every revision
n, steps, threads, warmup = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
numba.set_num_threads(threads)
s = 0.2
nx = max(2, round((n / 1.25) ** (1 / 3)))
ny, nz = round(1.25 * nx), nx
ov = [f"block.0.hi=[{nx*s},{ny*s},{nz*s}]", f"domain.hi=[{3*nx*s},{1.6*ny*s},{nz*s}]",
      "time.duration=100"]
sim = Simulation(load_scene(None, ov))
sim.run(max_steps=warmup)
t0, c0 = time.perf_counter(), time.process_time()
sim.run(max_steps=steps)
cpu = 1000 * (time.process_time() - c0) / steps
import sphsim
assert os.path.realpath(sphsim.__file__).startswith(os.path.realpath(os.getcwd())), sphsim.__file__
print(json.dumps({"n": sim.n, "ms": 1000 * (time.perf_counter() - t0) / steps, "cpu": cpu}))
"""

START = r"""
import numba, sys
from sphsim import load_scene, Simulation
numba.set_num_threads(int(sys.argv[1]))
Simulation(load_scene(None, ["time.duration=100"])).run(max_steps=2)
"""


def starts(a, trees, tmp) -> int:
    import resource

    def cpu() -> float:  # CPU s of the finished children (a cold start's compile helpers too)
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    cold: dict[str, list[float]] = {r: [] for r in a.revs}
    warm: dict[str, list[float]] = {r: [] for r in a.revs}
    cpus: dict[str, list[float]] = {r: [] for r in a.revs}
    for rnd in range(a.rounds):
        for rev, wt in trees.items():
            cache = tmp / f"start-{rnd}-{rev.replace('/', '_')}"
            env = dict(os.environ, PYTHONPATH=str(wt), SPHSIM_CACHE_DIR=str(cache))
            for into in (cold, warm):
                t0, c0 = time.perf_counter(), cpu()
                out = subprocess.run([sys.executable, "-c", START, str(a.threads)], env=env,
                                     capture_output=True, text=True, cwd=str(wt))
                if out.returncode:
                    print(f"{rev}: failed\n{out.stderr[-2000:]}")
                    return 1
                into[rev].append(time.perf_counter() - t0)
                if into is cold:
                    cpus[rev].append(cpu() - c0)
    print(f"{'revision':14s} {'cold s (median)':>16s} {'vs first':>9s} {'cold CPU s':>11s} "
          f"{'vs first':>9s} {'warm s (median)':>16s} {'vs first':>9s}")
    c0, w0 = statistics.median(cold[a.revs[0]]), statistics.median(warm[a.revs[0]])
    u0 = statistics.median(cpus[a.revs[0]])
    for rev in a.revs:
        c, w, u = statistics.median(cold[rev]), statistics.median(warm[rev]), statistics.median(cpus[rev])
        print(f"{rev:14s} {c:16.2f} {c0 / c:8.2f}x {u:11.1f} {u0 / u:8.2f}x {w:16.2f} {w0 / w:8.2f}x   "
              f"cold {', '.join(f'{t:.1f}' for t in cold[rev])}; warm {', '.join(f'{t:.2f}' for t in warm[rev])}")
    print(f"start of the built-in dam break + 2 steps, threads {a.threads}, {a.rounds} rounds")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("revs", nargs="+")
    ap.add_argument("--particles", type=int, default=10000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--start", action="store_true", help="time cold and warm starts instead")
    a = ap.parse_args()
    root = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="sphsim-revs-"))
    trees = {}
    for rev in a.revs:
        wt = tmp / rev.replace("/", "_")
        subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(wt), rev],
                       check=True, capture_output=True)
        trees[rev] = wt
    times: dict[str, list[float]] = {r: [] for r in a.revs}
    cpus: dict[str, list[float]] = {r: [] for r in a.revs}
    try:
        if a.start:
            return starts(a, trees, tmp)
        for rnd in range(a.rounds + 1):  # round 0 fills each revision's JIT cache
            for rev, wt in trees.items():
                env = dict(os.environ, PYTHONPATH=str(wt), SPHSIM_CACHE_DIR=str(tmp / "cache"))
                out = subprocess.run([sys.executable, "-c", WORKLOAD, str(a.particles), str(a.steps),
                                      str(a.threads), str(a.warmup)], env=env, capture_output=True, text=True,
                                     cwd=str(wt))  # not the checkout: '' on sys.path would win
                if out.returncode:
                    print(f"{rev}: failed\n{out.stderr[-2000:]}")
                    return 1
                res = json.loads(out.stdout.strip().splitlines()[-1])
                if rnd:
                    times[rev].append(res["ms"])
                    cpus[rev].append(res["cpu"])
        base = statistics.median(times[a.revs[0]])
        # CPU ms/step (the process's CPU time, all its threads): on a loaded machine less
        # disturbed than the wall time, as other processes' time is not counted
        cbase = statistics.median(cpus[a.revs[0]])
        print(f"{'revision':14s} {'ms/step (median)':>17s} {'runs':>24s} {'vs first':>9s} "
              f"{'CPU ms/step':>12s} {'vs first':>9s}")
        for rev in a.revs:
            med = statistics.median(times[rev])
            runs = ", ".join(f"{t:.2f}" for t in times[rev])
            cmed = statistics.median(cpus[rev])
            print(f"{rev:14s} {med:17.3f} {runs:>24s} {base / med:8.3f}x {cmed:12.3f} {cbase / cmed:8.3f}x")
        print(f"particles {res['n']}, threads {a.threads}, {a.steps} steps after {a.warmup} x "
              f"{a.rounds} rounds")
    finally:
        for wt in trees.values():
            subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(wt)],
                           capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
