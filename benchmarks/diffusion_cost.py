"""What the continuity equation and density diffusion cost a step: the Lobovsky 2D dam
break (configs/lobovsky2d.toml, its probes off) with the summed density, and with
density.method = "continuity" and each diffusion, side by side in one process.

    python benchmarks/diffusion_cost.py [--spacing 0.005] [--rounds 5] [--steps 300]
        [--warmup 2000] [--threads N]

Each simulation first steps --warmup steps (the collapse under way), then all take --steps
steps in turn, --rounds times; the medians of each round's ms/step (Simulation.advance)
and their ratios to the summed density are printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sphsim.scene.loader import load_scene  # noqa: E402
from sphsim.solver.simulation import Simulation  # noqa: E402

CASES = {"summation": [], "continuity": ["density.method=continuity"],
         "molteni": ["density.method=continuity", "density.diffusion=molteni"],
         "fourtakas": ["density.method=continuity", "density.diffusion=fourtakas"]}


def timed(sim, steps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.advance()
    return 1000 * (time.perf_counter() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--spacing", type=float, default=0.005)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=2000)
    ap.add_argument("--threads", type=int)
    a = ap.parse_args()
    if a.threads:
        import numba

        numba.set_num_threads(a.threads)
    sims = {}
    for name, ov in CASES.items():
        sc = load_scene(ROOT / "configs" / "lobovsky2d.toml", [f"fluid.spacing={a.spacing}"] + ov)
        sc.probes.clear()
        sc.gauges.clear()
        sc.forces.clear()
        sims[name] = sim = Simulation(sc)
        sim.stepper.neighbour_pass()
        timed(sim, a.warmup)
    rec = {k: [] for k in sims}
    for _ in range(a.rounds):
        for k, sim in sims.items():
            rec[k].append(timed(sim, a.steps))
    base = statistics.median(rec["summation"])
    print(f"Lobovsky 2D, spacing {a.spacing:g} m, {sims['summation'].n} particles; load "
          f"{os.getloadavg()[0]:.2f}; {a.rounds} rounds of {a.steps} steps after {a.warmup}")
    for k, v in rec.items():
        med = statistics.median(v)
        print(f"  {k:10s}: median {med:.3f} ms/step ({med / base:.3f}x); rounds "
              + " ".join(f"{x:.3f}" for x in v))


if __name__ == "__main__":
    main()
