"""What probes cost a step: the built-in dam break (3D) with and without a set of probes
(4 wall sensors, 2 gauges, 1 wall-patch force), side by side in one process.

    python benchmarks/probes_cost.py [--rounds 5] [--steps 200] [--warmup 300] [--threads N]

Both simulations step to the same point first (--warmup steps, the collapse under way),
then take --steps steps in turn, --rounds times; each round's ms/step is the whole
Simulation.advance (the step, the watch and the sampling), and the medians and their
ratio are printed. The probes sample after every step (probes.rate = 0: their most
costly use) and at 100 Hz.
"""

from __future__ import annotations

import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

from sphsim.scene.loader import builtin_scene_text, parse_scene  # noqa: E402
from sphsim.solver.simulation import Simulation  # noqa: E402
from side_by_side import arguments, interleave, report  # noqa: E402

PROBES = """
[probes]
rate = {rate}

[[probe]]
name = "s1"
at = [12.0, 0.2, 2.0]
[[probe]]
name = "s2"
at = [12.0, 0.6, 2.0]
[[probe]]
name = "s3"
at = [12.0, 1.2, 2.0]
[[probe]]
name = "floor"
at = [8.0, 0.0, 2.0]

[[gauge]]
name = "h1"
at = [4.0, 0.0, 2.0]
[[gauge]]
name = "h2"
at = [9.0, 0.0, 2.0]

[[force]]
name = "wall"
lo = [12.0, 0.0, 1.0]
hi = [12.0, 2.0, 3.0]
"""


def main() -> None:
    a = arguments(__doc__, steps=200, warmup=300)
    text = builtin_scene_text()
    cases = {"none": text, "every step": text + PROBES.format(rate=0.0),
             "100 Hz": text + PROBES.format(rate=100.0)}
    sims = {k: Simulation(parse_scene(t, f"<dambreak, probes: {k}>")) for k, t in cases.items()}
    rec = interleave(sims, a)
    # the sampling alone, on the same state (the pass and the values from its sums)
    sim = sims["every step"]
    one = []
    for _ in range(a.rounds * 20):
        t0 = time.perf_counter()
        sim.probes.sample(sim.stepper, sim.time, sim.steps)
        one.append(1000 * (time.perf_counter() - t0))
    sim.probes.take()
    n = sims["none"].n
    pts = len(sims["every step"].probes.points)
    print(f"dam break, {n} particles, {pts} sample points; load {os.getloadavg()[0]:.2f}; "
          f"{a.rounds} rounds of {a.steps} steps after {a.warmup}")
    print(f"  one sample alone: median {statistics.median(one):.3f} ms")
    report(rec, "none")


if __name__ == "__main__":
    main()
