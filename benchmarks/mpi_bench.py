"""One run on MPI ranks against one process with threads, side by side (issue 23).

    python benchmarks/mpi_bench.py [--particles 1000000] [--ranks 2] [--steps 30]
                                   [--warmup 10] [--rounds 2] [--scene configs/dambreak.toml]

Alternates, round by round, a run of --ranks processes x 1 numba thread (mpiexec) and one
process x --ranks threads on the same scene resized to --particles (sphsim bench's
resize_scene), each in a fresh process: --warmup steps untimed (the compile, the first
builds), then --steps steps timed one by one. Prints per configuration the median
ms/step, the speed ratio (ranks against threads), and for the ranks: the halo refreshes'
share of a step (a barrier before each, timed apart: the wait for the slowest rank),
the migrations' and halo making's (at builds), the bytes each rank sends
per step (refreshes, and builds averaged over the steps) and the halo's size. The load
(busy cores just before each run, psutil) is printed with each row; --json saves it all.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def worker(args) -> None:
    from sphsim.bench.speed import resize_scene
    from sphsim.parallel import world
    from sphsim.scene.loader import load_scene
    from sphsim.solver.simulation import Simulation

    comm = world()
    sc, count = resize_scene(load_scene(args.scene, []), args.particles)
    t0 = time.perf_counter()
    if comm is None:
        sim = Simulation(sc)
    else:
        from sphsim.parallel.rank import RankSimulation

        sim = RankSimulation(sc, comm)
    setup = time.perf_counter() - t0
    for _ in range(args.warmup):
        sim.advance()
    s = sim.stepper
    s.time_waits = comm is not None
    pt0 = dict(s.phase_time)
    b0 = (getattr(s, "bytes_sent", 0), getattr(s, "bytes_built", 0), s.builds,
          getattr(s, "exchange_time", 0.0))
    times = []
    for _ in range(args.steps):
        t = time.perf_counter()
        sim.advance()
        times.append(time.perf_counter() - t)
    pt = {k: s.phase_time[k] - pt0.get(k, 0.0) for k in s.phase_time}
    row = dict(particles=count, ranks=1 if comm is None else comm.Get_size(),
               threads=int(__import__("numba").get_num_threads()), setup_s=setup,
               ms_step=[1000 * x for x in times], phases_ms={k: 1000 * v / args.steps
                                                            for k, v in pt.items()},
               builds=s.builds - b0[2])
    if comm is not None:
        mine = dict(refresh_bytes=(s.bytes_sent - b0[0]) / args.steps,
                    build_bytes=(s.bytes_built - b0[1]) / args.steps,
                    exchange_ms=1000 * (s.exchange_time - b0[3]) / args.steps,
                    wait_ms=1000 * s.wait_time / args.steps,
                    own=int(s.n_own), halo=int(s.halo_idx.size), phases_ms=row["phases_ms"])
        every = comm.gather(mine, root=0)
        if comm.Get_rank():
            return
        row["per_rank"] = every
    Path(args.worker).write_text(json.dumps(row))


def run_config(args, ranks: int, threads: int) -> dict:
    import psutil

    out = Path(tempfile.mkstemp(suffix=".json")[1])
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), PYTHONPATH=str(ROOT))
    for name in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_SIZE"):
        env.pop(name, None)
    cmd = [sys.executable, __file__, "--worker", str(out), "--particles", str(args.particles),
           "--steps", str(args.steps), "--warmup", str(args.warmup), "--scene", args.scene]
    if ranks > 1:
        mpiexec = Path(sys.executable).parent / "mpiexec"
        cmd = [str(mpiexec) if mpiexec.exists() else "mpiexec", "-n", str(ranks)] + cmd
    busy = psutil.cpu_percent(interval=0.5) / 100 * psutil.cpu_count()
    subprocess.run(cmd, env=env, check=True)
    row = json.loads(out.read_text())
    out.unlink()
    row["busy_before"] = busy
    row["load_before"] = os.getloadavg()[0]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=1_000_000)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--scene", default=str(ROOT / "configs" / "dambreak.toml"))
    ap.add_argument("--json", help="save every row here")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    rows = []
    for r in range(args.rounds):
        for ranks, threads in ((1, args.ranks), (args.ranks, 1)):
            row = run_config(args, ranks, threads)
            row["round"] = r
            rows.append(row)
            med = float(np.median(row["ms_step"]))
            line = (f"round {r}  {ranks} rank(s) x {threads} thread(s)  {row['particles']:,} "
                    f"particles: median {med:.1f} ms/step (min {min(row['ms_step']):.1f}), "
                    f"{row['builds']} builds in {args.steps} steps; busy cores before "
                    f"{row['busy_before']:.2f}, load {row['load_before']:.2f}")
            if ranks > 1:
                pr = row["per_rank"]
                halo = [(p["phases_ms"]["halo"] - p["wait_ms"]) / med for p in pr]
                wait = [p["wait_ms"] / med for p in pr]
                exch = [p["exchange_ms"] / med for p in pr]
                line += ("\n    halo refreshes " + ", ".join(f"{100 * h:.1f}%" for h in halo)
                         + " of a step (waiting for the other ranks apart: "
                         + ", ".join(f"{100 * h:.1f}%" for h in wait)
                         + "); migration + halo making "
                         + ", ".join(f"{100 * e:.1f}%" for e in exch)
                         + "\n    bytes sent per step and rank: refreshes "
                         + ", ".join(f"{p['refresh_bytes'] / 1e6:.2f} MB" for p in pr)
                         + ", builds " + ", ".join(f"{p['build_bytes'] / 1e6:.2f} MB" for p in pr)
                         + "\n    own / halo particles: "
                         + ", ".join(f"{p['own']:,} / {p['halo']:,}" for p in pr))
            print(line, flush=True)
    for r in range(args.rounds):
        a, b = (float(np.median(x["ms_step"])) for x in rows[2 * r: 2 * r + 2])
        print(f"round {r}: {args.ranks} ranks x 1 thread run at {a / b:.3f}x the speed of "
              f"1 rank x {args.ranks} threads ({b:.1f} against {a:.1f} ms/step)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
