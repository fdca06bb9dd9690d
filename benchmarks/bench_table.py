"""Regenerate the performance tables and plots from `sphsim bench`.

    python benchmarks/bench_table.py                       # run the bench, update benchmarks/README.md
    python benchmarks/bench_table.py --particles 1e3..1e6*10 --threads 1,2
    python benchmarks/bench_table.py --from-json speed.json # no new run: tables from a saved run
    python benchmarks/bench_table.py --accuracy             # the Pareto table as well
    python benchmarks/bench_table.py --readme README.md     # also fill the README's block

The tables go between `<!-- bench:speed -->` ... `<!-- /bench:speed -->` (and
`bench:phases`, `bench:accuracy`; `bench:sweep` takes only the --extra-json
tables, as the top-level README does) markers in each target file; a file
without the markers is left alone and the block is printed instead. The plots
(speed.png, pareto.png) and the raw JSON go to benchmarks/results/.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
# the paper's functions (sums of the scheme's phases: sphsim.bench.speed.PAPER_PHASES)
PAPER_TICKS_PHASES = ("density", "pressure", "pressure_force", "viscosity_force", "gravity",
                      "update")


def run_bench(args: list[str], json_path: Path) -> dict:
    cmd = [sys.executable, "-m", "sphsim", "bench", *args, "--json", str(json_path)]
    print("running:", " ".join(cmd[2:]), file=sys.stderr)
    subprocess.run(cmd, check=True)
    return json.loads(json_path.read_text())


def _num(v, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _si(v) -> str:
    if v is None:
        return "-"
    for unit, div in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(v) >= div:
            return f"{v / div:.3g} {unit}"
    return f"{v:.3g}"


def speed_markdown(doc: dict) -> str:
    m = doc["machine"]
    rows = [r for r in doc["rows"] if not r.get("unstable")]
    lines = [f"`{doc['command']}` on {m['cpu']} ({m['cores']} cores), numba {m['numba_version']}, "
             f"numpy {m['numpy_version']}; production step, median of {rows[0]['repeat'] if rows else '-'} "
             "blocks (min..max).", "",
             "| particles | threads | ms/step (min..max) | steps/s | particle-steps/s | pairs/s "
             "| neighbours | sim s / wall s | bytes/particle | phases sum / step | clock cost |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {r['particles']:,} | {r['threads']} | {r['ms_per_step']:.3g} ({r['ms_min']:.3g}.."
            f"{r['ms_max']:.3g}) | {r['steps_per_s']:.4g} | {_si(r['particle_steps_per_s'])} | "
            f"{_si(r['pair_interactions_per_s'])} | {r['mean_neighbours']:.1f} | "
            f"{r['sim_s_per_wall_s']:.3g} | {r['alloc_bytes_per_particle']:.0f} | "
            f"{_num(100 * (r['fused_coverage'] or math.nan), '.1f')}% | "
            f"{_num(r['clock_cost_pct'], '.3f')}% |")
    for t, f in doc["fit"].items():
        up = (f"; N >= {f['n_upper_from']:,}: p = {f['p_upper']:.2f}" if f.get("p_upper") is not None
              else "")
        lines.append("")
        lines.append(f"Growth, {t} thread(s): ms/step ~ N^p with p = {_num(f['p'], '.2f')} over "
                     f"{f['n_min']:,}..{f['n_max']:,} particles{up}.")
    # other processes' CPU use just before the timings (busy_before, since 2026-12-21); older
    # files have only the load average, which also counts the bench's own compile
    others = m.get("busy_before", m.get("load_before"))
    what = ("other processes kept {:.1f} of {} cores busy just before the timings"
            if "busy_before" in m else "the load average was {:.1f} on {} cores before this run")
    busy = [r["threads"] for r in rows if others is not None and r["threads"] > 1
            and others + r["threads"] > m.get("cores_usable", m["cores"]) + 0.5]
    if busy:
        lines.append("Warning: " + what.format(others, m.get("cores_usable", m["cores"]))
                     + f"; the {max(busy)}-thread timings are inflated by other processes (each "
                     "parallel pass waits for a descheduled thread).")
    jit = doc.get("jit", {})
    if jit:
        lines.append(f"JIT: first step {jit.get('production_s', math.nan):.1f} s (production), "
                     f"{_num(jit.get('phased_s'), '.1f')} s (phased), {jit.get('how', '')}.")
    return "\n".join(lines)


def phases_markdown(doc: dict) -> str:
    from sphsim.bench.speed import PAPER_PHASES, PAPER_TICKS, PHASES, TICK_MS

    rows = [r for r in doc["rows"] if not r.get("unstable") and r.get("density_ms") is not None]
    if not rows:
        return "(no phase breakdown: run without --no-phases)"
    t0 = rows[0]["threads"]
    rows = [r for r in rows if r["threads"] == t0]
    lines = [f"The paper's seven phases as separate passes, ms/step ({t0} thread(s)); output: the "
             "writer per step at the scene's frame interval.", "",
             "| particles | " + " | ".join(PHASES) + " | output | sum / step | phased / production |",
             "|---:|" + "---:|" * (len(PHASES) + 3)]
    for r in rows:
        lines.append(f"| {r['particles']:,} | " + " | ".join(f"{r[f'{k}_ms']:.3g}" for k in PHASES)
                     + f" | {_num(r['output_ms'], '.3g')} | {100 * r['phase_coverage']:.1f}% | "
                       f"{r['phased_slowdown']:.2f} |")
    paper = [r for r in rows if r["particles_requested"] in PAPER_TICKS]
    if paper:
        lines += ["", "In the paper's ticks (1 tick = 1e-5 ms, as the paper states): sphsim / "
                  "Zhang 2024 Figures 3-4.", "",
                  "| particles (exact) | " + " | ".join(PAPER_TICKS_PHASES) + " | sum |",
                  "|---:|" + "---:|" * (len(PAPER_TICKS_PHASES) + 1)]
        for r in paper:
            pap = PAPER_TICKS[r["particles_requested"]]
            cells, so, sp = [], 0.0, 0.0
            for k in PAPER_TICKS_PHASES:
                ours = sum(r[f"{u}_ms"] for u in PAPER_PHASES[k]) / TICK_MS
                so += ours
                sp += pap[k]
                cells.append(f"{ours:,.0f} / {pap[k]:,}")
            cells.append(f"{so:,.0f} / {sp:,.0f}")
            lines.append(f"| {r['particles_requested']} ({r['particles']}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def accuracy_markdown(doc: dict) -> str:
    problems = doc["problems"]
    lines = [f"`{doc['command']}` on {doc['machine']['cpu']}. error: tanks p_rms; Martin & Moyce "
             "mean of front_rel_rms and height_rel_rms. score: mean of error / the defaults' error. "
             "Front: * Pareto against wall time, w against work (particle-steps).", "",
             "| point | score | wall s | front | " + " | ".join(f"{p} error | {p} wall s" for p in problems)
             + " |", "|---|---:|---:|:---:|" + "---:|---:|" * len(problems)]
    for r in doc["rows"]:
        flags = ("*" if r["pareto"] else "") + ("w" if r["pareto_work"] else "")
        cells = []
        for p in problems:
            e = r.get(f"{p}.error")
            cells.append("unstable" if e is None and r.get(f"{p}.unstable") else _num(e, ".3g"))
            cells.append(_num(r.get(f"{p}.wall_s"), ".2f"))
        lines.append(f"| {r['point']} | {_num(r['score'], '.3g')} | {_num(r['wall_s'], '.2f')} | "
                     f"{flags} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fill(path: Path, tag: str, block: str) -> bool:
    """Replace the text between <!-- bench:TAG --> and <!-- /bench:TAG --> in path."""
    if not path.exists():
        return False
    text = path.read_text()
    pat = re.compile(rf"(<!-- bench:{tag} -->\n).*?(<!-- /bench:{tag} -->)", re.S)
    if not pat.search(text):
        return False
    path.write_text(pat.sub(lambda m: m.group(1) + block + "\n" + m.group(2), text))
    return True


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--particles", default="500..10000")
    ap.add_argument("--threads", default=None)
    ap.add_argument("--repeat", default="5")
    ap.add_argument("--from-json", type=Path, help="make the tables from this saved speed JSON")
    ap.add_argument("--extra-json", type=Path, action="append", default=[],
                    help="another saved speed JSON whose table follows (e.g. a 1e4..1e6*10 run)")
    ap.add_argument("--accuracy", action="store_true", help="also run (or read) the accuracy sweep")
    ap.add_argument("--accuracy-json", type=Path, help="make the accuracy table from this JSON")
    ap.add_argument("--readme", type=Path, action="append", default=[],
                    help="another file with bench:* markers to fill (e.g. README.md)")
    a = ap.parse_args(argv)
    RESULTS.mkdir(exist_ok=True)
    targets = [HERE / "README.md", *a.readme]
    if a.from_json:
        speed = json.loads(a.from_json.read_text())
    else:
        args = ["--particles", a.particles, "--repeat", a.repeat, "--plot", str(RESULTS / "speed.png")]
        if a.threads:
            args += ["--threads", a.threads]
        speed = run_bench(args, RESULTS / "speed.json")
    extra = [speed_markdown(json.loads(p.read_text())) for p in a.extra_json]
    blocks = {"speed": "\n\n".join([speed_markdown(speed)] + extra),
              "phases": phases_markdown(speed)}
    if extra:
        blocks["sweep"] = "\n\n".join(extra)
    if a.accuracy or a.accuracy_json:
        if a.accuracy_json:
            acc = json.loads(a.accuracy_json.read_text())
        else:
            acc = run_bench(["--accuracy", "--plot", str(RESULTS / "pareto.png"),
                             "--csv", str(RESULTS / "accuracy.csv")], RESULTS / "accuracy.json")
        blocks["accuracy"] = accuracy_markdown(acc)
    for tag, block in blocks.items():
        done = [str(t) for t in targets if fill(t, tag, block)]
        if done:
            print(f"bench:{tag} -> {', '.join(done)}", file=sys.stderr)
        else:
            print(f"<!-- bench:{tag} -->\n{block}\n<!-- /bench:{tag} -->")


if __name__ == "__main__":
    main()
