"""What `sphsim sweep` gains and costs (issue 22): an 8-run study on Dask against the same runs
one after another, side by side, in rounds.

Each round, in this order:
  serial   the 8 runs one after another in this process, 1 Numba thread (Simulation,
           Writer, run: what `sphsim run` does, without its process start);
  2x1      the 8 runs as a study (driver.run_study) on a warm LocalCluster of 2 workers x
           1 Numba thread;
  1x2      the same on a warm LocalCluster of 1 worker x 2 Numba threads;
  loop     (--end-to-end) 8 `sphsim run --threads 1` processes one after another, as a
           hand-written shell loop does;
  command  (--end-to-end) `sphsim sweep STUDY.toml --workers 2 --threads 1` in a fresh
           process: its cluster's start and its workers' first loads included.
"Warm": both clusters are started, and each worker has run one tiny study (numba's
compiled passes loaded), before the rounds; the serial runs likewise follow a warm-up run.
Every run writes its HDF5 file (to a temporary folder).

Scheduling overhead per run, from each 2x1 study: (wall x workers - the sum of the runs'
task times) / runs, i.e. the time per run a worker was not inside a run (submission,
dispatch, the result's way back, the table writes, an idle worker at the end); and the
same from a study of 32 tiny runs (400 particles, a few steps), where it is nearly all there is.
"others" is the cores other processes (and the hypervisor) took during a round's three
timings (class Others): above about 0.1 the 2-thread and 2-worker figures are inflated.

    python benchmarks/sweep_bench.py                       # 3 rounds, ~4 min on 2 cores
    python benchmarks/sweep_bench.py --rounds 5 --end-to-end --json benchmarks/results/sweep.json

The runs are the repeats of one scene (a 2D column at rest in a tank, 6,400 particles by
default), so they cost the same and 8 split evenly over 2 workers. The machine this project
measures on is shared: compare the medians and ratios of one invocation, not single numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENE = """
[scene]
name = "sweep benchmark column"
dim = 2
[domain]
lo = [0.0, 0.0]
hi = [1.0, 0.6]
[fluid]
rest_density = 1000.0
spacing = {spacing!r}
h_ratio = 2.5
[eos]
model = "tait"
sound_speed = 20.0
[viscosity]
model = "morris"
nu = 1e-3
[time]
duration = {duration!r}
[output]
path = "bench.h5"
interval = 0.02
[[block]]
lo = [0.0, 0.0]
hi = [0.4, 0.4]
"""


def write_study(folder: Path, runs: int, spacing: float, duration: float, name: str) -> Path:
    scene = folder / f"{name}.scene.toml"
    scene.write_text(SCENE.format(spacing=spacing, duration=duration))
    study = folder / f"{name}.toml"
    study.write_text(f'[study]\nscene = "{scene.name}"\nfolder = "{name}.runs"\n[repeat]\ncount = {runs}\n')
    return study


def serial(study_path: Path, out: Path) -> float:
    """The study's runs one after another in this process (1 Numba thread); wall [s]."""
    from sphsim.io.writer import Writer
    from sphsim.scene.loader import parse_scene
    from sphsim.solver.simulation import Simulation
    from sphsim.sweep.study import load_study

    st = load_study(study_path)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for r in st.runs:
        sim = Simulation(parse_scene(st.scene_text, st.scene_source, r.overrides))
        w = Writer.create(out / r.file, sim, overwrite=True)
        sim.run(w)
        w.close("complete", "", sim)
    return time.perf_counter() - t0


def on_cluster(study_path: Path, cluster) -> tuple[float, list[dict]]:
    """The study on a running cluster, from an empty folder; (wall [s], rows)."""
    from sphsim.sweep.driver import run_study
    from sphsim.sweep.study import load_study

    st = load_study(study_path)
    shutil.rmtree(st.folder, ignore_errors=True)
    t0 = time.perf_counter()
    rows = run_study(st, cluster)
    wall = time.perf_counter() - t0
    bad = [r for r in rows if r["status"] != "complete"]
    if bad:
        sys.exit(f"sweep_bench: run {bad[0]['run']} ended {bad[0]['status']}: {bad[0].get('message')}")
    return wall, rows


def overhead(wall: float, rows: list[dict], workers: int) -> float:
    """s per run a worker slot spent outside a run."""
    return (wall * workers - sum(r["task_s"] for r in rows)) / len(rows)


def command(args: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "sphsim", *args], cwd=cwd, capture_output=True,
                       text=True)
    if p.returncode:
        sys.exit(f"sweep_bench: sphsim {' '.join(args)} failed ({p.returncode}):\n{p.stderr}")
    return time.perf_counter() - t0


class Others:
    """Cores that other processes (and the hypervisor's steal) took during a phase: the
    machine's busy CPU seconds less those of this process, its reaped children and the
    clusters' worker processes, over the phase's wall time. 0 on a quiet machine; near 1
    on these 2 cores means a 2-worker or 2-thread phase had one core, not two."""

    def __init__(self, pids=()):
        self.pids = list(pids)

    @staticmethod
    def _busy() -> float:
        import psutil

        t = psutil.cpu_times()
        return sum(t) - t.idle - getattr(t, "iowait", 0.0) - getattr(t, "guest", 0.0) - getattr(
            t, "guest_nice", 0.0)

    def _ours(self) -> float:
        import resource

        import psutil

        own = sum(resource.getrusage(w)[0] + resource.getrusage(w)[1]
                  for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
        for pid in self.pids:
            try:
                c = psutil.Process(pid).cpu_times()
                own += c.user + c.system
            except psutil.Error:
                pass
        return own

    def __enter__(self):
        self.t0, self.b0, self.o0 = time.perf_counter(), self._busy(), self._ours()
        return self

    def __exit__(self, *exc):
        wall = time.perf_counter() - self.t0
        self.cores = max(0.0, (self._busy() - self.b0 - (self._ours() - self.o0)) / wall)
        return False


def med(xs):
    return statistics.median(xs) if xs else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--spacing", type=float, default=0.005,
                    help="m; the column is 0.4 m square (0.005: 6,400 particles)")
    ap.add_argument("--duration", type=float, default=0.1, help="scene seconds per run")
    ap.add_argument("--tiny", type=int, default=32, help="tiny runs for the overhead study")
    ap.add_argument("--end-to-end", action="store_true",
                    help="also time 8 `sphsim run` processes against one `sphsim sweep` process")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args()

    import numba

    import dask
    import sphsim
    from sphsim.io.writer import cpu_name
    from sphsim.sweep import engine

    numba.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="sphsim-sweep-bench-"))
    study = write_study(tmp, a.runs, a.spacing, a.duration, "study")
    tiny = write_study(tmp, a.tiny, 0.02, 0.002, "tiny")
    warm = write_study(tmp, 2, 0.02, 0.002, "warm")
    from sphsim.sweep.study import load_study

    st = load_study(study)
    n = st.runs[0].particles
    print(f"sweep_bench: {a.runs} runs of {n:,} particles, {a.duration:g} s of scene time each; "
          f"{a.rounds} rounds; {engine.usable_cores()} cores ({cpu_name()}), "
          f"sphsim {sphsim.__version__}, dask {dask.__version__}, numba {numba.__version__}", flush=True)
    c21 = engine.local_cluster(2, 1, dashboard=None)
    c12 = engine.local_cluster(1, 2, dashboard=None)
    res: dict[str, list] = {k: [] for k in ("busy", "serial", "2x1", "1x2", "loop", "command", "overhead",
                                            "run_s_2x1", "run_s_1x2", "others_e2e")}
    try:
        for c in (c21, c12):  # warm: every worker loads the compiled passes once
            on_cluster(warm, c)
        serial(warm, tmp / "serial-warm")
        tw, trows = on_cluster(tiny, c21)
        tiny_over = overhead(tw, trows, 2)
        print(f"tiny study: {a.tiny} runs of {trows[0]['particles']} particles, "
              f"{trows[0]['steps']} steps: {tw:.2f} s, {tiny_over * 1000:.0f} ms per run outside "
              f"the runs (mean run task {med([r['task_s'] for r in trows]) * 1000:.0f} ms)", flush=True)
        print(f"{'round':>5} {'others':>6} {'serial 1x1':>11} {'study 2x1':>10} {'study 1x2':>10} "
              f"{'2x1/serial':>10} {'1x2/2x1':>8} {'overhead/run':>13}"
              + (f" {'loop of runs':>13} {'sweep cmd':>10} {'cmd/loop':>9} {'others':>6}"
                 if a.end_to_end else ""),
              flush=True)
        pids = [p for c in (c21, c12) for p in c.client.run(os.getpid).values()]
        for k in range(a.rounds):
            with Others(pids) as m:
                s = serial(study, tmp / "serial")
                w21, rows21 = on_cluster(study, c21)
                w12, rows12 = on_cluster(study, c12)
            busy = m.cores
            res["busy"].append(busy)
            o = overhead(w21, rows21, 2)
            for key, v in (("serial", s), ("2x1", w21), ("1x2", w12), ("overhead", o)):
                res[key].append(v)
            res["run_s_2x1"].append(med([r["wall_s"] for r in rows21]))
            res["run_s_1x2"].append(med([r["wall_s"] for r in rows12]))
            line = (f"{k + 1:>5} {busy:>6.2f} {s:>10.2f}s {w21:>9.2f}s {w12:>9.2f}s {w21 / s:>10.3f} "
                    f"{w12 / w21:>8.3f} {o:>12.3f}s")
            if a.end_to_end:
                loop = 0.0
                with Others() as m:
                    for _ in st.runs:  # (the repeats are the same scene)
                        loop += command(["run", str(study.parent / "study.scene.toml"), "--out",
                                         str(tmp / "loop.h5"), "--overwrite", "--threads", "1",
                                         "-q"], tmp)
                    shutil.rmtree(st.folder, ignore_errors=True)
                    cmd = command(["sweep", str(study), "--workers", "2", "--threads", "1", "-q"],
                                  tmp)
                res["loop"].append(loop)
                res["command"].append(cmd)
                res["others_e2e"].append(m.cores)
                line += f" {loop:>12.2f}s {cmd:>9.2f}s {cmd / loop:>9.3f} {m.cores:>6.2f}"
            print(line, flush=True)
    finally:
        c21.close()
        c12.close()
    r = {k: [x for x in v] for k, v in res.items()}
    ratio = [b / a_ for a_, b in zip(r["serial"], r["2x1"])]
    r12 = [b / a_ for a_, b in zip(r["2x1"], r["1x2"])]
    print(f"median {med(r['busy']):>6.2f} {med(r['serial']):>9.2f}s {med(r['2x1']):>9.2f}s {med(r['1x2']):>9.2f}s "
          f"{med(ratio):>10.3f} {med(r12):>8.3f} {med(r['overhead']):>12.3f}s"
          + (f" {med(r['loop']):>12.2f}s {med(r['command']):>9.2f}s "
             f"{med([c / l for c, l in zip(r['command'], r['loop'])]):>9.3f} "
             f"{med(r['others_e2e']):>6.2f}" if a.end_to_end else ""))
    print(f"goals: 2x1 / serial <= 0.55 (median {med(ratio):.3f}, rounds {min(ratio):.3f}.."
          f"{max(ratio):.3f}); overhead per run < 0.5 s (median {med(r['overhead']):.3f} s; "
          f"tiny runs {tiny_over:.3f} s). One run's own wall time: {med(r['run_s_2x1']):.2f} s "
          f"in 2x1, {med(r['run_s_1x2']):.2f} s in 1x2 (2 threads: "
          f"{med(r['run_s_2x1']) / med(r['run_s_1x2']):.2f}x faster per run)")
    if a.json:
        Path(a.json).write_text(json.dumps(dict(
            command=" ".join(["python"] + sys.argv), runs=a.runs, particles=n,
            duration=a.duration, cores=engine.usable_cores(), cpu=cpu_name(),
            sphsim=sphsim.__version__, dask=dask.__version__, tiny_overhead_s=tiny_over,
            rounds=r, ratio_2x1_serial=ratio, ratio_1x2_2x1=r12), indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":  # (the clusters' worker processes re-import this file)
    main()
