"""The Lobovsky et al. (2014) H = 300 mm dam break, 2D (configs/lobovsky2d.toml), against
the measured pressures on the downstream wall: sensor 1's impact time, first peak and
mean over T = 3.2-3.55 (sphsim.accuracy.metrics.impact_metrics) at each spacing given, and a
plot of sensors 1, 3 and 4, simulated against measured.

    python benchmarks/lobovsky.py [--spacing 0.01 0.005] [--plot docs/img/lobovsky2d.png]
        [--duration 0.65] [--keep DIR] [--set TABLE.KEY=VALUE ...] [--replot]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sphsim.accuracy.metrics import impact_metrics, lobovsky_sensors  # noqa: E402
from sphsim.io.reader import open_run  # noqa: E402

DATA = ROOT.parent / "shared" / "reference" / "validation" / "lobovsky2014_H300_pressure_s1_s3_s4.csv"
H, G, RHO = 0.3, 9.81, 1000.0


def simulate(spacing: float, duration: float, out: Path, overrides=(), replot=False) -> dict:
    """Run the scene at a spacing (replot: read the file an earlier run left); returns
    sensor -> (T, p / (rho g H)), and wall_s, particles, steps."""
    from sphsim.io.writer import Writer
    from sphsim.scene.loader import load_scene
    from sphsim.solver.simulation import Simulation

    wall = math.nan
    if not replot:
        sc = load_scene(ROOT / "configs" / "lobovsky2d.toml",
                        [f"fluid.spacing={spacing}", f"time.duration={duration}", *overrides])
        sim = Simulation(sc)
        w = Writer.create(out, sim, overwrite=True)
        t0 = time.perf_counter()
        sim.run(w)
        wall = time.perf_counter() - t0
        w.close("complete", "", sim)
    with open_run(out) as run:
        pr = run.probes()
        steps, n = int(run.steps[-1]), int(run.counts[-1])
    T = pr["time"] * math.sqrt(G / H)
    res = {int(k[1:]): (T, it["data"] / (RHO * G * H)) for k, it in pr["items"].items()
           if k.startswith("s")}
    res.update(wall_s=wall, particles=n, steps=steps)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--spacing", type=float, nargs="+", default=[0.01, 0.005])
    ap.add_argument("--duration", type=float, default=0.65, help="s (T = 3.6 at 0.65 s)")
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--keep", type=Path, default=Path("/tmp"), help="folder for the runs' files")
    ap.add_argument("--replot", action="store_true",
                    help="read the runs' files in --keep instead of running them")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="TABLE.KEY=VALUE", help="a scene override for every run")
    a = ap.parse_args()
    exp = lobovsky_sensors(DATA)
    m = impact_metrics(*exp[1])
    print(f"load {os.getloadavg()[0]:.2f}")
    print(f"measured  sensor 1: impact T {m['impact_T']:.3f}, first peak {m['peak']:.3f}, "
          f"mean T 3.2-3.55 {m['mean']:.3f} (p / rho g H)")
    runs = {}
    for s in a.spacing:
        r = simulate(s, a.duration, a.keep / f"lobovsky2d_{s:g}.h5", a.overrides, a.replot)
        runs[s] = r
        q = impact_metrics(*r[1])
        print(f"spacing {s:g} m ({r['particles']} particles, {r['steps']} steps, "
              f"{r['wall_s']:.0f} s): impact T {q['impact_T']:.3f} "
              f"({100 * (q['impact_T'] / m['impact_T'] - 1):+.1f} %), first peak {q['peak']:.3f} "
              f"({100 * (q['peak'] / m['peak'] - 1):+.0f} %), mean {q['mean']:.3f} "
              f"({100 * (q['mean'] / m['mean'] - 1):+.0f} %)")
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        for ax, sensor in zip(axes, (1, 3, 4)):
            for s, r in runs.items():
                ax.plot(*r[sensor], lw=0.8, label=f"sphsim, spacing {s * 1000:g} mm")
            ax.plot(*exp[sensor], "k.", ms=3, label="Lobovsky et al. 2014 (digitised)")
            ax.set_ylabel(f"sensor {sensor}: p / (rho g H)")
            ax.set_ylim(-0.2, 4.0)
            ax.grid(alpha=0.3)
            ax.axvspan(3.2, 3.55, color="0.9")
        axes[0].legend(fontsize=8)
        axes[-1].set_xlabel("T = t sqrt(g / H)")
        axes[-1].set_xlim(0, a.duration * math.sqrt(G / H))
        fig.suptitle("Lobovsky 2014 dam break, H = 300 mm, 2D: downstream wall pressure"
                     + (f"\n{', '.join(a.overrides)}" if a.overrides else ""), fontsize=9)
        fig.tight_layout()
        fig.savefig(a.plot, dpi=110)
        print(f"wrote {a.plot}")


if __name__ == "__main__":
    main()
