"""Simulations stepped in turn in one process (the machine is shared and noisy: only
figures taken side by side compare): the helpers of probes_cost.py and diffusion_cost.py."""

from __future__ import annotations

import argparse
import statistics
import time


def arguments(doc: str, steps: int, warmup: int, **extra) -> argparse.Namespace:
    """--rounds, --steps, --warmup, --threads (set at once) and the extra options given
    as name=(type, default)."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--warmup", type=int, default=warmup)
    ap.add_argument("--threads", type=int)
    for name, (kind, default) in extra.items():
        ap.add_argument(f"--{name}", type=kind, default=default)
    a = ap.parse_args()
    if a.threads:
        import numba

        numba.set_num_threads(a.threads)
    return a


def timed(sim, steps: int) -> float:
    """ms per Simulation.advance over `steps` steps."""
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.advance()
    return 1000 * (time.perf_counter() - t0) / steps


def interleave(sims: dict, a: argparse.Namespace) -> dict:
    """Each simulation's start and a.warmup steps, then a.steps steps of each in turn,
    a.rounds times: name -> the rounds' ms/step."""
    for sim in sims.values():
        sim.stepper.neighbour_pass()
        timed(sim, a.warmup)
    rec = {k: [] for k in sims}
    for _ in range(a.rounds):
        for k, sim in sims.items():
            rec[k].append(timed(sim, a.steps))
    return rec


def report(rec: dict, base: str) -> None:
    """Each case's median and its ratio to the base case's, and the rounds."""
    ref = statistics.median(rec[base])
    for k, v in rec.items():
        med = statistics.median(v)
        print(f"  {k:10s}: median {med:.3f} ms/step ({med / ref:.3f}x); rounds "
              + " ".join(f"{x:.3f}" for x in v))
