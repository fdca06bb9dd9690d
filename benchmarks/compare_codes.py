"""Run a dam break of the same particle count in sphsim and in other SPH codes.

    python benchmarks/compare_codes.py                     # 10,000 particles, all cores
    python benchmarks/compare_codes.py --particles 5000 --threads 1
    python benchmarks/compare_codes.py --python /path/to/venv/bin/python   # where the others live

Codes, each run once, in its own process (so one code's crash or threads cannot
touch another's):

- sphsim: the built-in dam break resized to N (`sphsim bench`'s production step).
- SPlisHSPlasH (`pysplishsplash`), WCSPH and DFSPH, on its stock
  DamBreakModel scene with the particle radius set so that its fluid block
  holds about N particles. Importing pysplishsplash segfaults on machines
  where two copies of libglvnd clash (the wheel's and the system's); the run
  preloads the system's libGLdispatch.so.0 and libGLX.so.0 (LD_PRELOAD), which
  cures it.
- PySPH (`pysph`): its dam_break_3d example with the particle spacing set so
  that it holds about N fluid particles.

For each: particles, ms/step (median over the timed steps, after a warm-up),
particle-steps/s, time step and simulated seconds per wall second, and the
ratio to sphsim. The codes solve different equations with different time
steps (SPlisHSPlasH's DFSPH is incompressible and takes far longer steps), so
sim s / wall s is the fairer comparison of what a user waits for, ms/step of
the cost per step. Nothing is installed: a code that is missing is skipped
with a message saying how to get it (pip install pysplishsplash / pysph, in
a separate environment if you like, given with --python).
"""

from __future__ import annotations

import argparse
import ctypes.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

GL_LIBS = ("libGLdispatch.so.0", "libGLX.so.0")
GL_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib")


# ---------------------------------------------------------------------------
# workers (run in a child process, print one JSON line)


def _median_step(stamps, warm):
    """stamps: [(wall, sim_time)] after each step. Median ms/step and sim s / wall s
    over the steps after the first `warm`."""
    import statistics

    s = stamps[warm:]
    if len(s) < 3:
        return None, None, None
    dw = [b[0] - a[0] for a, b in zip(s, s[1:])]
    dt = [b[1] - a[1] for a, b in zip(s, s[1:])]
    return (1e3 * statistics.median(dw), (s[-1][1] - s[0][1]) / (s[-1][0] - s[0][0]),
            statistics.median(dt))


def worker_sphsim(n: int, steps: int, threads: int | None) -> dict:
    import numba

    from sphsim.bench.speed import bench_point, resize_scene
    from sphsim.scene.loader import load_scene

    if threads:
        numba.set_num_threads(threads)
    sc, exact = resize_scene(load_scene(None), n)
    row = bench_point(sc, n, steps=steps, repeat=3, min_time=0.3, output_frames=0,
                      overhead=False, phased=False)
    return dict(code="sphsim", method="WCSPH (Zhang 2024 corrected, linear EOS)",
                particles=row["particles"], ms_per_step=row["ms_per_step"], dt=row["dt_s"],
                sim_s_per_wall_s=row["sim_s_per_wall_s"], threads=numba.get_num_threads(),
                setup_s=row["first_step_s"])


def _splishsplash(n: int, method: str, sim_time: float, on_step=None, dt: float = 0.0):
    """SPlisHSPlasH's stock DamBreakModel with the particle radius set so that its fluid block
    holds about n particles, run to sim_time with `method`; on_step(sph) after every step;
    dt > 0: a fixed step (its CFL rule on the flow speed otherwise, which for WCSPH ignores
    the speed of sound). Returns (stamps [(wall, sim time)] after each step, particles, total
    wall s)."""
    import time

    import pysplishsplash as sph

    exe_dir = Path(sys.executable).parent
    stock = exe_dir / "data" / "Scenes" / "DamBreakModel.json"
    if not stock.exists():
        raise RuntimeError(f"the stock scene {stock} is missing (it ships with the wheel)")
    scene = json.loads(stock.read_text())
    blk = scene["FluidBlocks"][0]
    vol = 1.0
    for a, b, s in zip(blk["start"], blk["end"], blk.get("scale", [1, 1, 1])):
        vol *= (b - a) * s
    scene["Configuration"]["particleRadius"] = 0.5 * (vol / n) ** (1 / 3)
    scene["Configuration"]["simulationMethod"] = {"WCSPH": 0, "DFSPH": 4}[method]
    if dt > 0:
        scene["Configuration"].update(cflMethod=0, timeStepSize=dt)
    tmp = Path(tempfile.mkdtemp(prefix="sphsim-cmp-"))
    try:
        (tmp / "Scenes").mkdir()
        os.symlink(exe_dir / "data" / "models", tmp / "models")
        path = tmp / "Scenes" / "dam.json"
        path.write_text(json.dumps(scene))
        base = sph.Exec.SimulatorBase()
        base.init(sceneFile=str(path), useGui=False, outputDir=str(tmp / "out"),
                  initialPause=False, useCache=False, stopAt=sim_time)
        stamps, count = [], []

        def cb():
            stamps.append((time.perf_counter(), sph.TimeManager.getCurrent().getTime()))
            if not count:
                count.append(sph.Simulation.getCurrent().getFluidModel(0).numActiveParticles())
            if on_step is not None:
                on_step(sph)

        base.setTimeStepCB(cb)
        t0 = time.perf_counter()
        base.run()
        total = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return stamps, (count[0] if count else None), total


def worker_splishsplash(n: int, method: str, sim_time: float, warm: int) -> dict:
    stamps, particles, total = _splishsplash(n, method, sim_time)
    ms, rate, dt = _median_step(stamps, warm)
    return dict(code="SPlisHSPlasH", method=method, particles=particles,
                ms_per_step=ms, dt=dt,
                sim_s_per_wall_s=rate, steps=len(stamps), total_s=total,
                threads=int(os.environ.get("OMP_NUM_THREADS", "0")) or None)


# -- the cube dam break (configs/cube_dambreak.toml) in every code: --scene cube --------------

FRONT_TIMES = (0.2, 0.4, 0.6, 0.8)  # s: where each code's front (largest x) is reported
CUBE_N = 10_648  # 22^3, the scene's particles
WCSPH_DT = 0.000245  # s: sphsim WCSPH's step on the cube (c = 45 m/s), for SPlisHSPlasH WCSPH


def _cube_row(code, method, stamps, fronts, errs, particles, wall):
    """The row of a cube run: wall s to the end, median ms/step, mean dt, mean density error,
    the fronts [m from the back wall]."""
    import statistics

    dw = [b[0] - a[0] for a, b in zip(stamps, stamps[1:])]
    steps = len(stamps)
    return dict(code=code, method=method, particles=int(particles), wall_s=wall, steps=steps,
                ms_per_step=1e3 * statistics.median(dw) if dw else None,
                mean_dt=stamps[-1][1] / steps if steps else None,
                mean_density_error=sum(errs) / len(errs) if errs else None,
                fronts={str(t): fronts.get(t) for t in FRONT_TIMES}, t_end=stamps[-1][1])


def worker_cube_sphsim(scheme: str, until: float, threads: int | None) -> dict:
    """sphsim on configs/cube_dambreak[_dfsph].toml to `until`: the steps timed one by one
    (the compile before them excluded); the density error mean max(rho/rho0 - 1, 0) of the
    summed densities every 10 steps (both schemes: the same measure)."""
    import time

    import numba
    import numpy as np

    from sphsim.errors import UnstableError
    from sphsim.scene.loader import load_scene
    from sphsim.solver.simulation import Simulation

    if threads:
        numba.set_num_threads(threads)
    cfg = Path(__file__).resolve().parents[1] / "configs" / (
        "cube_dambreak_dfsph.toml" if scheme == "dfsph" else "cube_dambreak.toml")
    sc = load_scene(cfg, [f"time.duration={until}"])
    sim = Simulation(sc)
    sim.summary()  # (compiles the passes)
    rho0 = sc["fluid.rest_density"]
    st = sim.stepper
    stamps, errs, fronts, nxt, failed = [], [], {}, 0, None
    t0 = time.perf_counter()
    try:
        while sim.time < until * (1 - 1e-12):
            sim.advance()
            stamps.append((time.perf_counter(), sim.time))
            if sim.steps % 10 == 0:
                errs.append(float(np.maximum(st.rho[:st.n] / rho0 - 1, 0).mean()))
            while nxt < len(FRONT_TIMES) and sim.time >= FRONT_TIMES[nxt] - 1e-9:
                fronts[FRONT_TIMES[nxt]] = float(st.pos[0, :st.n].max())
                nxt += 1
    except UnstableError as e:
        failed = str(e)[:300]
    row = _cube_row("sphsim", scheme.upper(), [(w - t0, t) for w, t in stamps], fronts, errs,
                    st.n, time.perf_counter() - t0)
    row.update(threads=numba.get_num_threads(), failed=failed)
    return row


def worker_cube_splishsplash(method: str, until: float) -> dict:
    """SPlisHSPlasH's DamBreakModel at 10,648 particles: its box is centred on x = 0 (the
    back wall at x = -2), so the fronts are its largest x + 2; the density error the same
    measure as sphsim's, from its densities every 10 steps."""
    import numpy as np

    errs, fronts, nxt = [], {}, [0]

    def on_step(sph):
        fm = sph.Simulation.getCurrent().getFluidModel(0)
        t = sph.TimeManager.getCurrent().getTime()
        k = on_step.k = getattr(on_step, "k", 0) + 1
        want = nxt[0] < len(FRONT_TIMES) and t >= FRONT_TIMES[nxt[0]] - 1e-9
        if k % 10 and not want:
            return
        m = fm.numActiveParticles()
        if k % 10 == 0:
            rho = np.array([fm.getDensity(i) for i in range(m)])
            errs.append(float(np.maximum(rho / fm.getDensity0() - 1, 0).mean()))
        if want:
            fronts[FRONT_TIMES[nxt[0]]] = float(max(fm.getPosition(i)[0] for i in range(m))) + 2.0
            nxt[0] += 1

    # WCSPH at sphsim WCSPH's step on this scene (its CFL rule would take 0.005 s, unstable)
    stamps, particles, total = _splishsplash(CUBE_N, method, until, on_step,
                                             dt=WCSPH_DT if method == "WCSPH" else 0.0)
    # (the wall time from the first step on: its run() first builds the walls' volume maps)
    t0 = stamps[0][0] - (stamps[1][0] - stamps[0][0] if len(stamps) > 1 else 0.0)
    return _cube_row("SPlisHSPlasH", method, [(w - t0, t) for w, t in stamps], fronts, errs,
                     particles, total)


def cube_table(results) -> str:
    def f(v, fmt):
        return format(v, fmt) if v is not None else "-"

    lines = ["| code | threads | t reached [s] | wall [s] | ms/step | mean dt [s] | mean density "
             "error [%] | front 0.2 / 0.4 / 0.6 / 0.8 s [m] |", "|---|---|---|---|---|---|---|---|"]
    for r in results:
        if "error" in r:
            lines.append(f"| {r.get('code', '?')} {r.get('method', '')} | | failed: {r['error'][:80]} |"
                         " | | | | |")
            continue
        fr = " / ".join(f(r["fronts"].get(str(t)), ".3f") for t in FRONT_TIMES)
        err = r.get("mean_density_error")
        note = " (unstable: stopped)" if r.get("failed") else ""
        lines.append(f"| {r['code']} {r['method']} | {r.get('threads') or '-'} | "
                     f"{f(r.get('t_end'), '.3f')}{note} | {f(r.get('wall_s'), '.1f')} | "
                     f"{f(r.get('ms_per_step'), '.2f')} | {f(r.get('mean_dt'), '.3g')} | "
                     f"{f(100 * err if err is not None else None, '.3f')} | {fr} |")
    return "\n".join(lines)


def worker_pysph(n: int, sim_time: float, warm: int) -> dict:
    import time

    from pysph.examples.dam_break_3d import DamBreak3D

    stamps = []

    class Timed(DamBreak3D):
        def post_step(self, solver):  # PySPH calls this after every step
            stamps.append((time.perf_counter(), solver.t))

    def fluid_count(app):
        arrays = {pa.name: pa for pa in app.particles}
        pa = arrays.get("fluid", app.particles[0])
        return pa.get_number_of_particles()

    omp = ["--openmp"] if os.environ.get("OMP_NUM_THREADS", "2") != "1" else []
    tmp = Path(tempfile.mkdtemp(prefix="sphsim-pysph-"))
    try:
        # its geometry is fixed; pick dx for about n fluid particles from a probe at dx = 0.1
        probe = Timed(output_dir=str(tmp / "probe"))
        probe.run(["--dx", "0.1", "--tf", "1e-9", "--disable-output", "-q"] + omp)
        n0 = fluid_count(probe)
        stamps.clear()
        dx = 0.1 * (n0 / n) ** (1 / 3)
        app = Timed(output_dir=str(tmp / "run"))
        t0 = time.perf_counter()
        app.run(["--dx", f"{dx:.6g}", "--tf", str(sim_time), "--disable-output", "-q"] + omp)
        total = time.perf_counter() - t0
        count = fluid_count(app)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    ms, rate, dt = _median_step(stamps, warm)
    return dict(code="PySPH", method="WCSPH (dam_break_3d example)", particles=count,
                ms_per_step=ms, dt=dt, sim_s_per_wall_s=rate, steps=len(stamps), total_s=total,
                threads=int(os.environ.get("OMP_NUM_THREADS", "0")) or None)


# ---------------------------------------------------------------------------
# the parent


def gl_preload() -> str | None:
    found = []
    for lib in GL_LIBS:
        for d in GL_DIRS:
            p = Path(d) / lib
            if p.exists():
                found.append(str(p))
                break
        else:
            name = ctypes.util.find_library(lib.split(".so")[0][3:])
            if not name:
                return None
            found.append(name)
    return ":".join(found)


def has_module(python: str, module: str, env=None) -> bool:
    r = subprocess.run([python, "-c", f"import importlib.util, sys; "
                        f"sys.exit(0 if importlib.util.find_spec({module!r}) else 1)"],
                       env=env, capture_output=True)
    return r.returncode == 0


def run_worker(python: str, args: list[str], env: dict, timeout: float) -> dict:
    cmd = [python, str(Path(__file__).resolve()), "--worker", *args]
    try:
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return dict(error=f"timed out after {timeout:.0f} s")
    for line in reversed(r.stdout.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
    why = "segmentation fault" if r.returncode == -11 else f"exit status {r.returncode}"
    return dict(error=f"{why}: {' | '.join(tail)}")


def markdown(results, skipped, a) -> str:
    def f(v, fmt):
        return format(v, fmt) if v is not None else "-"

    lines = [f"`python benchmarks/compare_codes.py --particles {a.particles}"
             + (f" --threads {a.threads}" if a.threads else "") + f" --sim-time {a.sim_time}`; "
             f"one run each, {a.threads or os.cpu_count()} thread(s).", "",
             "| code | method | particles | ms/step | particle-steps/s | dt [s] | sim s / wall s "
             "| ms/step / sphsim's | sim s/s / sphsim's |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        if "error" in r:
            lines.append(f"| {r.get('code')} | {r.get('method')} | failed: {r['error']} | | | | | | |")
            continue
        lines.append(f"| {r['code']} | {r['method']} | {f(r.get('particles'), ',')} | "
                     f"{f(r.get('ms_per_step'), '.3g')} | {f(r.get('particle_steps_per_s'), '.3g')} | "
                     f"{f(r.get('dt'), '.3g')} | {f(r.get('sim_s_per_wall_s'), '.3g')} | "
                     f"{f(r.get('ms_ratio_to_sphsim'), '.3g')} | {f(r.get('rate_ratio_to_sphsim'), '.3g')} |")
    lines += [f"\nSkipped: {s}" for s in skipped]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--particles", type=int, default=10_000)
    ap.add_argument("--threads", type=int, default=None, help="threads for every code (default: all)")
    ap.add_argument("--python", default=sys.executable,
                    help="the interpreter that has pysplishsplash / pysph (default: this one)")
    ap.add_argument("--sim-time", type=float, default=0.1,
                    help="scene seconds SPlisHSPlasH and PySPH run (the first steps are a warm-up)")
    ap.add_argument("--steps", type=int, default=None, help="sphsim steps per timed block")
    ap.add_argument("--timeout", type=float, default=900)
    ap.add_argument("--json", type=Path, help="also write the results here")
    ap.add_argument("--fill", type=Path, action="append", default=[],
                    help="fill the <!-- bench:codes --> block of this file (e.g. benchmarks/README.md)")
    ap.add_argument("--scene", choices=("resized", "cube"), default="resized",
                    help="resized: the built-in dam break resized to --particles (per-step cost); "
                    "cube: configs/cube_dambreak.toml, SPlisHSPlasH's DamBreakModel geometry at "
                    "10,648 particles, in sphsim WCSPH and DFSPH and SPlisHSPlasH WCSPH and "
                    "DFSPH, to --until (wall time, ms/step, mean dt, density error, fronts)")
    ap.add_argument("--until", type=float, default=1.0, help="--scene cube: scene seconds")
    ap.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)

    if a.worker:
        kind, rest = a.worker[0], a.worker[1:]
        if kind == "cube_sphsim":
            out = worker_cube_sphsim(rest[0], float(rest[1]), int(rest[2]) if rest[2] != "-" else None)
        elif kind == "cube_splishsplash":
            out = worker_cube_splishsplash(rest[0], float(rest[1]))
        elif kind == "sphsim":
            out = worker_sphsim(int(rest[0]), int(rest[1]) if rest[1] != "-" else None,
                                int(rest[2]) if rest[2] != "-" else None)
        elif kind == "splishsplash":
            out = worker_splishsplash(int(rest[0]), rest[1], float(rest[2]), 5)
        else:
            out = worker_pysph(int(rest[0]), float(rest[1]), 5)
        print(json.dumps(out))
        return 0

    env = dict(os.environ)
    if a.threads:
        env["OMP_NUM_THREADS"] = str(a.threads)
        env["NUMBA_NUM_THREADS"] = str(max(a.threads, 1))
    results, skipped = [], []
    if a.scene == "cube":
        return main_cube(a, env)
    print(f"dam break, about {a.particles:,} particles, "
          f"{a.threads or os.cpu_count()} thread(s)", file=sys.stderr)
    results.append(run_worker(sys.executable, ["sphsim", str(a.particles), str(a.steps or "-"),
                                               str(a.threads or "-")], env, a.timeout))
    pre = gl_preload()
    senv = dict(env)
    if pre:
        senv["LD_PRELOAD"] = ":".join(x for x in (pre, env.get("LD_PRELOAD")) if x)
    if has_module(a.python, "pysplishsplash", senv):
        if not pre:
            print("note: the system's libGLdispatch.so.0 / libGLX.so.0 were not found; "
                  "pysplishsplash may segfault on import", file=sys.stderr)
        for method in ("WCSPH", "DFSPH"):
            print(f"running SPlisHSPlasH {method} ...", file=sys.stderr)
            r = run_worker(a.python, ["splishsplash", str(a.particles), method, str(a.sim_time)],
                           senv, a.timeout)
            r.setdefault("code", "SPlisHSPlasH")
            r.setdefault("method", method)
            results.append(r)
    else:
        skipped.append(f"SPlisHSPlasH: pysplishsplash is not importable by {a.python} "
                       "(pip install pysplishsplash, then give that interpreter with --python)")
    if has_module(a.python, "pysph", env):
        print("running PySPH ...", file=sys.stderr)
        r = run_worker(a.python, ["pysph", str(a.particles), str(a.sim_time)], env, a.timeout)
        r.setdefault("code", "PySPH")
        r.setdefault("method", "WCSPH (dam_break_3d example)")
        results.append(r)
    else:
        skipped.append(f"PySPH: pysph is not importable by {a.python} (pip install pysph; it "
                       "compiles its kernels with a C compiler)")

    ref = results[0]
    print(f"\n{'code':<14} {'method':<38} {'particles':>9} {'ms/step':>9} {'part-steps/s':>12} "
          f"{'dt [s]':>9} {'sim s/wall s':>12} {'x sphsim (ms/step)':>18} {'x sphsim (sim s/s)':>18}")
    for r in results:
        if "error" in r:
            print(f"{r.get('code', '?'):<14} {r.get('method', ''):<38} failed: {r['error']}")
            continue
        ms, rate, n = r.get("ms_per_step"), r.get("sim_s_per_wall_s"), r.get("particles")
        pss = n * 1e3 / ms if ms and n else None
        r["particle_steps_per_s"] = pss
        rel_ms = ms / ref["ms_per_step"] if ms and "error" not in ref else None
        rel_rate = rate / ref["sim_s_per_wall_s"] if rate and "error" not in ref else None
        r["ms_ratio_to_sphsim"], r["rate_ratio_to_sphsim"] = rel_ms, rel_rate

        def f(v, fmt):
            return format(v, fmt) if v is not None else "-"

        print(f"{r['code']:<14} {r['method'][:38]:<38} {f(n, ','):>9} {f(ms, '.3f'):>9} "
              f"{f(pss, '.3g'):>12} {f(r.get('dt'), '.3g'):>9} {f(rate, '.3g'):>12} "
              f"{f(rel_ms, '.3g'):>18} {f(rel_rate, '.3g'):>18}")
    for s in skipped:
        print(f"skipped: {s}")
    print("(ms/step ratio above 1: slower per step than sphsim; sim s/s ratio above 1: more scene "
          "time per wall second than sphsim)")
    if a.fill:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_table import fill

        block = markdown(results, skipped, a)
        for path in a.fill:
            print(f"bench:codes -> {path}" if fill(path, "codes", block) else
                  f"{path}: no <!-- bench:codes --> block", file=sys.stderr)
    if a.json:
        a.json.write_text(json.dumps(dict(particles=a.particles, threads=a.threads, results=results,
                                          skipped=skipped), indent=1))
    return 0


def main_cube(a, env) -> int:
    """--scene cube: every code on the one scene, each in its own process."""
    results = []
    for scheme in ("wcsph", "dfsph"):
        print(f"running sphsim {scheme} to t = {a.until} s ...", file=sys.stderr)
        results.append(run_worker(sys.executable, ["cube_sphsim", scheme, str(a.until),
                                                   str(a.threads or "-")], env, a.timeout))
    pre = gl_preload()
    senv = dict(env)
    if pre:
        senv["LD_PRELOAD"] = ":".join(x for x in (pre, env.get("LD_PRELOAD")) if x)
    if has_module(a.python, "pysplishsplash", senv):
        for method in ("DFSPH", "WCSPH"):
            print(f"running SPlisHSPlasH {method} to t = {a.until} s ...", file=sys.stderr)
            r = run_worker(a.python, ["cube_splishsplash", method, str(a.until)], senv, a.timeout)
            r.setdefault("code", "SPlisHSPlasH")
            r.setdefault("method", method)
            r.setdefault("threads", a.threads)
            results.append(r)
    else:
        print(f"skipped: SPlisHSPlasH: pysplishsplash is not importable by {a.python} "
              "(pip install pysplishsplash)", file=sys.stderr)
    print(cube_table(results))
    if a.json:
        a.json.write_text(json.dumps(dict(scene="cube", until=a.until, threads=a.threads,
                                          results=results), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
