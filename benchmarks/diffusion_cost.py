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

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from sphsim.scene.loader import load_scene  # noqa: E402
from sphsim.solver.simulation import Simulation  # noqa: E402
from side_by_side import arguments, interleave, report  # noqa: E402

CASES = {"summation": ["density.method=summation", "density.diffusion=none"],
         "continuity": ["density.method=continuity", "density.diffusion=none"],
         "molteni": ["density.method=continuity", "density.diffusion=molteni"],
         "fourtakas": ["density.method=continuity", "density.diffusion=fourtakas"]}


def main() -> None:
    a = arguments(__doc__, steps=300, warmup=2000, spacing=(float, 0.005))
    sims = {}
    for name, ov in CASES.items():
        sc = load_scene(ROOT / "configs" / "lobovsky2d.toml", [f"fluid.spacing={a.spacing}"] + ov)
        sc.probes.clear()
        sc.gauges.clear()
        sc.forces.clear()
        sims[name] = Simulation(sc)
    rec = interleave(sims, a)
    print(f"Lobovsky 2D, spacing {a.spacing:g} m, {sims['summation'].n} particles; load "
          f"{os.getloadavg()[0]:.2f}; {a.rounds} rounds of {a.steps} steps after {a.warmup}")
    report(rec, "summation")


if __name__ == "__main__":
    main()
