"""Regenerate the stability map of docs/stability.md.

Each row runs one scene at one extreme setting and reports what happened:

  stable      ran to the end; energy not created beyond the tolerance (5 % of the
              initial kinetic + potential + elastic energy), nothing outside the
              domain, no NaN
  stopped     the stability watch stopped it: the step, the time and the cause
              (the output would keep every frame up to then)
  SILENT      ran to the end but created energy (or lost particles out of the
              domain) without the watch noticing (this must never appear)
  HANG        did not finish in the time allowed (must never appear)

Sweeps (base scene: the Martin & Moyce 2D column at a/10, 200 particles, 0.3 s,
a violent free-surface flow; the particle-count sweep uses a resting 3D tank):
fixed dt from 0.1x to 10x the sound CFL limit (h/2)/c, and adaptive; sound speed
from 0.3x to 100x sqrt(2 g H); viscosity from 0 to 1 m^2/s (morris) and epsilon
from 0 to 100 Pa s (mueller); particle count from 1 to 100,000 (1,000,000 with
--huge); tightly packed starts (the block's particles at 0.5-0.9 of the rest
spacing); kernel pairs against h/spacing (the energy-inconsistent spiky gradient).

    python benchmarks/stability_map.py                 # every sweep, Markdown to stdout
    python benchmarks/stability_map.py --only dt,count # some sweeps
    python benchmarks/stability_map.py --huge          # adds the 1,000,000-particle row (~25 min, 344 MB)
    python benchmarks/stability_map.py --doc docs/stability.md   # refresh the table in the docs

Each run happens in a child process with a time limit (--timeout, default 600 s),
so a hang is reported rather than suffered.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MM = ROOT / "configs" / "martin_moyce_2d.toml"
TANK3D = ROOT / "configs" / "tank3d.toml"
A = 0.05715  # m, the column width
SPACING = A / 10
ENERGY_TOL = 0.05  # of the initial total (kinetic + potential + elastic) energy


def _short(cause: str) -> str:
    """A watch cause in a few words (the full message is in the run's output)."""
    import re

    m = re.match(r"total energy .* grew by (\d+) %", cause)
    if m:
        return f"energy watch (+{m.group(1)} %)"
    return cause.split(" (")[0]


def run_one(path: str, overrides: list[str], duration: float | None, q) -> None:
    """Child process: run the scene, sample energy, report a dict on q."""
    import numpy as np

    from sphsim.accuracy import metrics
    from sphsim.errors import UnstableError
    from sphsim.scene.loader import load_scene
    from sphsim.solver.simulation import Simulation

    ov = list(overrides) + ([f"time.duration={duration}"] if duration else [])
    try:
        sc = load_scene(path, ov)
        sim = Simulation(sc)
    except Exception as e:  # noqa: BLE001 - a bad setting is a row, not a crash
        q.put(dict(outcome="refused", note=f"{type(e).__name__}: {e}"[:160]))
        return
    lo, hi = np.array(sc["domain.lo"]), np.array(sc["domain.hi"])
    rec = metrics.Recorder(sim, every=sc["time.duration"] / 200)
    outside = [0]
    vmax = [0.0]
    rmax = [0.0]

    def prog(s):
        rec(s)
        if s.steps % 5 == 0 or s.time >= sc["time.duration"] * (1 - 1e-9):
            x = s.field("position")
            outside[0] = max(outside[0], int(np.count_nonzero((x < lo) | (x > hi))))
            v = s.field("velocity")
            if len(v):
                vmax[0] = max(vmax[0], float(np.sqrt((np.asarray(v, float) ** 2).sum(1)).max()))
                rmax[0] = max(rmax[0], float(s.field("density").max()) / sc["fluid.rest_density"])

    t0 = time.perf_counter()
    out = dict(particles=sim.n, steps=0, outcome="stable", note="")
    try:
        out["memory_mb"] = sim.stepper.bytes_allocated() / 2**20
        sim.run(progress=prog)
    except UnstableError as e:
        out["outcome"] = "stopped"
        u = sim.unstable
        cause = "; ".join(_short(c) for c in u["causes"])
        out["note"] = f"step {u['step']}, t = {u['time']:.3g} s: {cause}"
    except Exception as e:  # noqa: BLE001
        out["outcome"] = "CRASH"
        out["note"] = f"{type(e).__name__}: {e}"[:160]
    out["wall_s"] = time.perf_counter() - t0
    out["steps"] = sim.steps
    out["ms_per_step"] = 1000 * out["wall_s"] / max(sim.steps, 1)
    rec.sample(sim)
    g = float(np.linalg.norm(sc["gravity.g"]))
    E0 = rec.E[0]  # kinetic + potential + elastic at the start
    e_ref = max(abs(E0), 1e-300) if sim.n else 1.0
    # growth while the run went on (a stopped run's last state is the failing one)
    upto = len(rec.E) - (1 if out["outcome"] == "stopped" else 0)
    growth = (max(rec.E[:max(upto, 1)]) - E0) / e_ref if sim.n else 0.0
    H = max(b["hi"][1] - b["lo"][1] for b in sc.blocks) if sc.blocks else 1.0
    vphys = math.sqrt(2 * g * H) if g > 0 else max(vmax[0], 1e-300)
    out.update(energy_growth=growth, vmax_rel=vmax[0] / vphys if vphys else 0.0,
               vmax_c=vmax[0] / sc["eos.sound_speed"], rho_max=rmax[0], outside=outside[0],
               dt_mean=sim.time / max(sim.steps, 1))
    if out["outcome"] == "stable" and (growth > ENERGY_TOL or outside[0]):
        out["outcome"] = "SILENT"
        out["note"] = (f"energy +{100 * growth:.0f} %" + (f", {outside[0]} outside" if outside[0]
                                                          else ""))
    q.put(out)


def run(path, overrides, duration=None, timeout=600.0) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=run_one, args=(str(path), list(overrides), duration, q))
    t0 = time.perf_counter()
    p.start()
    p.join(timeout)
    if p.is_alive():
        p.kill()
        p.join()
        return dict(outcome="HANG", note=f"no result in {timeout:.0f} s", wall_s=timeout)
    try:
        r = q.get(timeout=5)
    except Exception:  # noqa: BLE001
        return dict(outcome="CRASH", note=f"child exit {p.exitcode}",
                    wall_s=time.perf_counter() - t0)
    return r


# ---------------------------------------------------------------------------
# sweeps: (label, scene, overrides, duration)


def mm(*ov):
    return (MM, [f"fluid.spacing={SPACING}", *ov], 0.3)


def sweeps(huge: bool) -> dict[str, list]:
    g, H = 9.81, 2 * A
    vref = math.sqrt(2 * g * H)
    c0 = 15.0  # the scene's sound speed
    h = 2.5 * SPACING
    dt_cfl = 0.5 * h / c0  # CFL number 1 on the sound limit
    out = {}
    out["dt"] = [(f"adaptive (time.dt = 0)", *mm())] + [
        (f"fixed dt = {f:g} x (h/2)/c", *mm(f"time.dt={f * dt_cfl!r}")) for f in
        (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0)]
    out["stiffness"] = [(f"c = {f:g} sqrt(2gH) = {f * vref:.3g} m/s, adaptive",
                         *mm(f"eos.sound_speed={f * vref!r}")) for f in (0.3, 1, 3, 10, 30, 100)]
    out["stiffness"] += [(f"c = {f:g} sqrt(2gH), fixed dt of c = 10 sqrt(2gH)",
                          *mm(f"eos.sound_speed={f * vref!r}",
                              f"time.dt={0.25 * 0.5 * h / (10 * vref)!r}")) for f in (30, 100)]
    out["viscosity"] = [(f"morris nu = {nu:g} m^2/s", *mm(f"viscosity.nu={nu!r}"))
                        for nu in (0.0, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)]
    out["viscosity"] += [(f"mueller epsilon = {e:g} Pa s",
                          *mm("viscosity.model='mueller'", "viscosity.nu=0.0",
                              f"viscosity.epsilon={e!r}")) for e in (0.0, 0.1, 1.0, 10.0, 100.0)]
    counts = [1, 10, 100, 1000, 10_000, 100_000] + ([1_000_000] if huge else [])
    out["count"] = []
    for n in counts:
        k = max(1, round(n ** (1 / 3)))
        s = 0.4 / k
        out["count"].append((f"{k ** 3:,} particles (3D tank, {k}^3, 0.05 s)", TANK3D,
                             [f"fluid.spacing={s!r}"], 0.05))
    # particles of the rest mass rho0 s^2 placed f s apart: the start is 1/f^2 too dense
    out["packed"] = [(f"block at {f:g} x the rest spacing (rho ~ {f ** -2:.2g} rho0)",
                      MM, [f"fluid.spacing={f * SPACING!r}", f"fluid.h={h!r}",
                           f"fluid.mass={1000.0 * SPACING ** 2!r}", "fluid.rest_density=1000.0"],
                      0.3) for f in (0.9, 0.7, 0.5)]
    out["kernels"] = []
    for dens, grad in (("wendland", "density"), ("poly6", "density"), ("poly6", "spiky")):
        for hr in (2.0, 2.5, 3.0):
            out["kernels"].append((f"{dens} + {grad} gradient, h = {hr:g} spacings",
                                   *mm(f"kernel.density='{dens}'", f"kernel.gradient='{grad}'",
                                       f"fluid.h_ratio={hr}")))
    return out


def table(rows: list[tuple[str, dict]]) -> str:
    lines = ["| setting | outcome | steps | mean dt [s] | max v / sqrt(2gH) | max rho/rho0 | "
             "energy growth (of E0) | ms/step | note |", "|---|---|---|---|---|---|---|---|---|"]
    for label, r in rows:
        f = lambda k, fmt: (fmt.format(r[k]) if k in r else "")  # noqa: E731
        lines.append(f"| {label} | {r['outcome']} | {f('steps', '{:,}')} | {f('dt_mean', '{:.2g}')} | "
                     f"{f('vmax_rel', '{:.2f}')} | {f('rho_max', '{:.3f}')} | "
                     f"{f('energy_growth', '{:+.3f}')} | {f('ms_per_step', '{:.2f}')} | "
                     f"{r.get('note', '')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", help="comma-separated sweeps: dt, stiffness, viscosity, count, "
                    "packed, kernels")
    ap.add_argument("--huge", action="store_true", help="add the 1,000,000-particle row")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per run")
    ap.add_argument("--out", help="write the Markdown here as well as to stdout")
    ap.add_argument("--doc", help="replace the map between the <!-- stability-map --> markers "
                    "of this file (docs/stability.md)")
    ap.add_argument("--json", help="write the raw results here")
    a = ap.parse_args(argv)
    sw = sweeps(a.huge)
    names = a.only.split(",") if a.only else list(sw)
    md, raw = [], {}
    for name in names:
        rows = []
        for label, path, ov, dur in sw[name]:
            r = run(path, ov, dur, a.timeout)
            rows.append((label, r))
            raw.setdefault(name, []).append(dict(label=label, overrides=ov, duration=dur, **r))
            print(f"[{name}] {label}: {r['outcome']} {r.get('note', '')}", file=sys.stderr)
        md.append(f"### {name}\n\n{table(rows)}\n")
    text = "\n".join(md)
    print(text)
    if a.out:
        Path(a.out).write_text(text)
    if a.doc:
        doc = Path(a.doc)
        body = doc.read_text()
        start, end = "<!-- stability-map -->", "<!-- /stability-map -->"
        i, j = body.index(start) + len(start), body.index(end)
        doc.write_text(body[:i] + "\n" + text + "\n" + body[j:])
    if a.json:
        Path(a.json).write_text(json.dumps(raw, indent=1))
    bad = [r for rs in raw.values() for r in rs if r["outcome"] in ("SILENT", "HANG", "CRASH")]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
