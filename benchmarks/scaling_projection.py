"""Projected strong and weak scaling of a run on MPI ranks (docs/scaling.md), from the
compute and the exchange per step measured by benchmarks/mpi_bench.py:

    python benchmarks/scaling_projection.py [--compute-us 0.16] [--bytes 64] [--gbit 10]
                                            [--latency-us 30] [--layers 2.3]

A step on a rank costs compute-us x (own + halo particles) (the passes run over the halo
too) plus its exchange: two halo refreshes (bytes per halo particle, over a network of
--gbit Gbit/s, one message per neighbour each) and three reductions (log2 R messages each),
--latency-us a message. The halo of a subdomain is the particles within --layers lattice
layers ((1 + skin) h / spacing: 1.15 x 2 at the defaults) of its faces. Subdomains:
slabs (what sphsim does) of a cubic domain filled with fluid, and cubes (a 3D
decomposition, not implemented) for comparison.
"""

from __future__ import annotations

import argparse
import math


def halo_slab(n: float, ranks: int, layers: float) -> float:
    """The largest slab halo: an interior slab's two faces of the domain's cross-section
    (one with two ranks)."""
    if ranks == 1:
        return 0.0
    side = n ** (1 / 3)
    # (a slab thinner than the halo takes it from further ranks: still layers deep)
    return (1 if ranks == 2 else 2) * layers * side * side


def halo_cube(n: float, ranks: int, layers: float) -> float:
    """An interior cube's halo (all six faces, edges and corners: pessimistic at few ranks)."""
    if ranks == 1:
        return 0.0
    k = (n / ranks) ** (1 / 3)
    return (k + 2 * layers) ** 3 - k ** 3


def step_s(n, ranks, halo_fn, a) -> tuple[float, float, float]:
    """(seconds a step, of which exchange, halo/own)."""
    own = n / ranks
    halo = halo_fn(n, ranks, a.layers)
    compute = a.compute_us * 1e-6 * (own + halo)
    if ranks == 1:
        return compute, 0.0, 0.0
    neighbours = 2 if halo_fn is halo_slab else 26
    lat = a.latency_us * 1e-6
    exch = (2 * halo * a.bytes / (a.gbit * 1e9 / 8) + 2 * neighbours * lat
            + 3 * math.ceil(math.log2(ranks)) * lat)
    return compute + exch, exch, halo / own


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compute-us", type=float, default=0.16,
                    help="us per particle-step on one core (measured: docs/scaling.md)")
    ap.add_argument("--bytes", type=float, default=64.0,
                    help="bytes a halo particle per step (3D float32: 6 + 10 values of 4 B)")
    ap.add_argument("--gbit", type=float, default=10.0)
    ap.add_argument("--latency-us", type=float, default=30.0)
    ap.add_argument("--layers", type=float, default=2.3)
    a = ap.parse_args()
    ranks = (1, 2, 4, 8, 16, 32, 64)
    print("strong scaling (efficiency t1 / (R tR); halo / own in brackets)")
    for n in (1e6, 1e7, 1e8):
        for name, fn in (("slabs", halo_slab), ("cubes", halo_cube)):
            t1 = step_s(n, 1, fn, a)[0]
            cells = []
            for r in ranks:
                t, e, h = step_s(n, r, fn, a)
                cells.append(f"{t1 / (r * t):.2f} ({h:.2g})")
            print(f"| {n:.0e} | {name} | " + " | ".join(cells) + " |")
    print("weak scaling, 1e6 particles a rank (efficiency t1 / tR; exchange ms in brackets)")
    for name, fn in (("slabs", halo_slab), ("cubes", halo_cube)):
        t1 = step_s(1e6, 1, fn, a)[0]
        cells = []
        for r in ranks:
            t, e, h = step_s(1e6 * r, r, fn, a)
            cells.append(f"{t1 / t:.2f} ({1e3 * e:.2g})")
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
