"""`sphsim bench`: solver speed against particle count, and (--accuracy) the
speed / accuracy trade of the knobs a scene sets.

Speed: for each particle count the scene (default: the built-in dam break) is
resized about its domain's low corner, with spacing and h fixed, so that it
holds about that many particles; then a first step (JIT compile, or loading
the compiled code from numba's disk cache) is timed on its own, and `repeat`
blocks of `steps` steps are timed from the same state. Reported per count:
median ms/step and its spread, steps/s (the paper's frame rate),
particle-steps/s, neighbour-pair interactions/s, mean neighbours, the
paper's per-phase times (ms and ticks of 1e-5 ms, Zhang 2024 Figures 3-4),
the writer's time per frame, the cost of the phase clocks, memory per
particle and the fitted growth exponent p of ms/step ~ N^p.

Accuracy: `--accuracy` runs the reference problems (sphsim.accuracy.metrics) at points
that move one knob at a time away from the shipped defaults, and reports each
problem's error against wall time with the Pareto front marked.

The CSV / JSON columns are documented in docs/benchmarks.md (and tested).
"""

from __future__ import annotations

import csv
import gc
import json
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import click
import numpy as np

from ..accuracy.metrics import PRIMARY, REFERENCES, configs_dir
from ..console import HELP
from ..physics.kernels import KERNELS
from ..solver.scheme import Step
from ..solver.wcsph import WCSPH

# the units a step times (the scheme's declaration): each phase (the phased step), or each
# of the production step's fused passes
PHASES = WCSPH().units(phased=True)
FUSED_PHASES = WCSPH().units(phased=False)

# ---------------------------------------------------------------------------
# the paper's figures (Zhang 2024, Figures 3 and 4): average time per call in
# ticks (the paper: 1 tick = 1e-5 ms), for its Unity CPU implementation.

TICK_MS = 1e-5
PAPER_TICKS = {
    # N: neighbour search (fused with density), pressure calculation, pressure force,
    #    viscosity force, external forces, particle update
    500: dict(density=17960, pressure=50, pressure_force=3322, viscosity_force=3651,
              gravity=67, update=1191),
    1000: dict(density=58287, pressure=100, pressure_force=8913, viscosity_force=9915,
               gravity=133, update=2349),
    1500: dict(density=116800, pressure=159, pressure_force=16141, viscosity_force=17948,
               gravity=196, update=4066),
    2000: dict(density=190119, pressure=210, pressure_force=24005, viscosity_force=26793,
               gravity=261, update=5421),
    2500: dict(density=282017, pressure=260, pressure_force=34745, viscosity_force=38872,
               gravity=325, update=7754),
}
PAPER_NAMES = dict(density="Neighbour Search", pressure="Pressure Calculation",
                   pressure_force="Pressure Force", viscosity_force="Viscosity Force",
                   gravity="External Forces", update="Particle Update")
# the paper's functions as sums of the scheme's phases: its neighbour search is the lists and
# the density (fused in its Algorithm 1), its particle update the update, walls and watch
PAPER_PHASES = dict(density=("lists", "density"), pressure=("pressure",),
                    pressure_force=("pressure_force",), viscosity_force=("viscosity_force",),
                    gravity=("gravity",), update=("update", "walls", "watch"))

DEFAULT_STEP = 500  # the paper's Section 4.3 steps particle counts by 500

# ---------------------------------------------------------------------------
# particle-count ranges

_NUM = re.compile(r"^(?P<m>(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?)(?P<s>[kKmM]?)$")
_SUFFIX = {"": 1, "k": 1_000, "K": 1_000, "m": 1_000_000, "M": 1_000_000}
MAX_COUNT = 1 << 28


class RangeError(ValueError):
    """A particle-count range that cannot be read (the message says why and how)."""


def parse_count(tok: str) -> int:
    """One particle count: 500, 1e4, 10k, 2.5k, 1M."""
    t = tok.strip()
    m = _NUM.match(t)
    if not m:
        raise RangeError(f"{tok!r} is not a number; write a count such as 500, 1e4, 10k or 1M")
    v = float(m.group("m")) * _SUFFIX[m.group("s")]
    if not math.isfinite(v) or abs(v - round(v)) > 1e-6 * max(1.0, v):
        raise RangeError(f"{tok!r} is not a whole number of particles")
    v = int(round(v))
    if v < 1:
        raise RangeError(f"{tok!r}: a particle count must be at least 1")
    if v > MAX_COUNT:
        raise RangeError(f"{tok!r}: at most {MAX_COUNT:,} particles are supported")
    return v


def _parse_range(tok: str) -> list[int]:
    a_txt, rest = tok.split("..", 1)
    kind, step_txt = "add", None
    if ":" in rest:
        rest, step_txt = rest.split(":", 1)
    elif "*" in rest:
        rest, step_txt = rest.split("*", 1)
        kind = "mul"
    a, b = parse_count(a_txt), parse_count(rest)
    if b < a:
        raise RangeError(f"{tok!r} runs downwards; write A..B with A <= B, e.g. {b}..{a}")
    if kind == "add":
        step = DEFAULT_STEP if step_txt is None else parse_count(step_txt)
        return list(range(a, b + 1, step))
    try:
        f = float(step_txt)
    except ValueError:
        raise RangeError(f"{tok!r}: the factor after '*' must be a number above 1, "
                         f"e.g. 1e3..1e6*10") from None
    if not (math.isfinite(f) and f > 1):
        raise RangeError(f"{tok!r}: the factor after '*' must be above 1, e.g. 1e3..1e6*10")
    out, k = [], 0
    while True:
        v = a * f**k
        if v > b * (1 + 1e-9):
            break
        out.append(int(round(v)))
        k += 1
    return out


def parse_counts(text: str) -> list[int]:
    """Particle counts from A..B (step 500), A..B:STEP, A..B*FACTOR, or a comma list
    of counts and ranges. Returns sorted, distinct counts."""
    if not text or not text.strip():
        raise RangeError("no particle count given; write e.g. 500..10000 or 1e3..1e6*10")
    out: set[int] = set()
    for tok in text.split(","):
        tok = tok.strip()
        if not tok:
            raise RangeError(f"{text!r} has an empty item; separate counts with single commas")
        out.update(_parse_range(tok) if ".." in tok else [parse_count(tok)])
    return sorted(out)


class CountsType(click.ParamType):
    name = "RANGE"

    def convert(self, value, param, ctx):
        if isinstance(value, list):
            return value
        try:
            return parse_counts(str(value))
        except RangeError as e:
            self.fail(f"{e} (forms: 500..10000, 500..10000:250, 1e3..1e6*10, 500,1k,2k)",
                      param, ctx)


def parse_threads(text: str | None) -> list[int | None]:
    if text is None:
        return [None]
    try:
        vals = [int(x) for x in str(text).split(",")]
    except ValueError:
        raise click.BadParameter(f"{text!r}: give a thread count or a comma list, e.g. 1,2",
                                 param_hint="--threads") from None
    import numba

    top = numba.config.NUMBA_NUM_THREADS
    for v in vals:
        if not 1 <= v <= top:
            raise click.BadParameter(f"{v}: this machine allows 1..{top} threads",
                                     param_hint="--threads")
    return vals


# ---------------------------------------------------------------------------
# resizing a scene to N particles


def _vec(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def _block_count(lo, hi, s) -> int:
    return int(np.prod([math.floor((b - a) / s + 1e-9) for a, b in zip(lo, hi)]))


def scene_count(sc) -> int:
    """Particles the scene's blocks start with."""
    return sum(_block_count(b["lo"], b["hi"], sc["fluid.spacing"]) for b in sc.blocks)


def up_axis(sc) -> int:
    g = [abs(x) for x in sc["gravity.g"]]
    return int(np.argmax(g)) if max(g) > 0 else 1


def resize_scene(sc, n: int):
    """The scene with its domain, blocks, obstacles and emitter positions scaled about
    domain.lo (spacing and h fixed) so that its blocks hold about n particles: one
    factor f on every axis (the shape stays) times a factor g near 1 on the up axis
    that fine-tunes the count. Returns (scene, exact count)."""
    if not sc.blocks:
        raise click.UsageError(f"{sc.source}: the scene has no [[block]] to resize; give a "
                               "scene with a block of fluid")
    s, dim, lo0 = sc["fluid.spacing"], sc.dim, np.asarray(sc["domain.lo"], float)
    n0 = scene_count(sc)
    u = up_axis(sc)
    lens = np.array([[b["hi"][a] - b["lo"][a] for a in range(dim)] for b in sc.blocks])  # (nb, dim)
    f0 = (n / n0) ** (1.0 / dim)
    fs = f0 * np.linspace(0.8, 1.25, 181)
    gs = np.linspace(0.8, 1.25, 181)
    best = None
    for f in fs:
        base = np.floor(lens * f / s + 1e-9)  # (nb, dim) counts per axis
        if np.any(np.delete(base, u, axis=1) < 1):
            continue
        others = np.prod(np.delete(base, u, axis=1), axis=1)  # (nb,)
        up = np.floor(lens[:, u][None, :] * f * gs[:, None] / s + 1e-9)  # (ng, nb)
        cnt = (up * others[None, :]).sum(1)
        ok = (up >= 1).all(1)
        for k in np.flatnonzero(ok):
            err = abs(cnt[k] - n)
            key = (err if err > 0.002 * n else 0, abs(math.log(gs[k])), abs(math.log(f / f0)), err)
            if best is None or key < best[0]:
                best = (key, f, gs[k], int(cnt[k]))
    if best is None:
        raise click.UsageError(f"{n} particles are too few for {sc.source}: its blocks would be "
                               "thinner than the spacing; ask for more particles")
    _, f, g, count = best
    scale = np.full(dim, f)
    scale[u] *= g

    def sc_pt(p):
        return lo0 + (np.asarray(p, float) - lo0) * scale

    ov = [f"domain.hi={_vec(sc_pt(sc['domain.hi']))}"]
    for i, b in enumerate(sc.blocks):
        ov += [f"block.{i}.lo={_vec(sc_pt(b['lo']))}", f"block.{i}.hi={_vec(sc_pt(b['hi']))}"]
    for i, o in enumerate(sc.obstacles):
        ov += [f"obstacle.{i}.lo={_vec(sc_pt(o['lo']))}", f"obstacle.{i}.hi={_vec(sc_pt(o['hi']))}"]
    for i, e in enumerate(sc.emitters):
        ov += [f"emitter.{i}.position={_vec(sc_pt(e['position']))}"]
    out = sc.with_overrides(ov)
    return out, scene_count(out)


# ---------------------------------------------------------------------------
# machine


def machine_info() -> dict:
    from ..io.writer import run_info

    info = run_info()
    info["cores"] = os.cpu_count()
    try:
        info["cores_usable"] = len(os.sched_getaffinity(0))
    except AttributeError:
        info["cores_usable"] = os.cpu_count()
    import numba

    info["threading_layer"] = _threading_layer()
    info["max_threads"] = int(numba.config.NUMBA_NUM_THREADS)
    return info


def busy_cores(interval: float = 0.5) -> float:
    """How many cores other processes keep busy now: the machine's CPU use over
    `interval` seconds while this process sleeps (its numba threads wait passively).
    Unlike the load average, a minute's decaying mean, this leaves out the bench's own
    compile and a run of ours that ended just before."""
    import psutil

    return psutil.cpu_percent(interval=interval) / 100.0 * (psutil.cpu_count() or 1)


def _threading_layer() -> str:
    import numba

    try:
        return numba.threading_layer()
    except ValueError:  # no parallel function has run yet
        return "unset"


def _rss() -> int:
    import psutil

    return int(psutil.Process().memory_info().rss)


def _peak_rss() -> int:
    try:
        import resource

        kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return int(kb * (1 if sys.platform == "darwin" else 1024))
    except (ImportError, OSError):
        return _rss()


# Each timed block starts from the same saved state, so with a neighbour-list build
# (step.py); at least this many steps amortise it (a 1M-particle block of 3 steps
# spent a third of its steps building)
MIN_BLOCK = 10
MAX_BLOCK = 2000
PROBE_WALL = 60.0  # s: the longest untimed run that looks for the lists' rebuild interval


# ---------------------------------------------------------------------------
# the untimed step (for the cost of the phase clocks)


def _step_untimed(st, dt_rule):
    """The production Stepper.step without its per-unit clock reads: the same units in the
    same order. Checked against Stepper.step (bit-identical state after one step from the
    same state) before it is used."""
    step = Step(dt_rule)
    for _, run in st._units:
        run(st, step)
    return step.dt, step.nbad


def untimed_matches(sim) -> bool:
    """True when _step_untimed does exactly what Stepper.step does (one step from the
    same state); False (the A/B check is then skipped) when Stepper.step has changed."""
    st = sim.stepper
    if getattr(st, "phased", False):
        return False
    state = sim.get_state()
    saved = dict(st.phase_time)
    try:
        sim.set_state(state)
        st.step(sim._dt_rule)
        a = (st.pos[:, :st.n].copy(), st.vel[:, :st.n].copy(), st.rho[:st.n].copy(),
             st.prs[:st.n].copy())
        sim.set_state(state)
        _step_untimed(st, sim._dt_rule)
        b = (st.pos[:, :st.n], st.vel[:, :st.n], st.rho[:st.n], st.prs[:st.n])
        return all(np.array_equal(x, y) for x, y in zip(a, b))
    except Exception:  # noqa: BLE001 - a changed Stepper: the check is skipped, not the bench
        return False
    finally:
        sim.set_state(state)
        st.phase_time.clear()
        st.phase_time.update(saved)


def clock_cost_s(phases: int) -> float:
    """Seconds that `phases + 1` perf_counter reads and `phases` dict updates cost
    (what Stepper.step adds per step), measured here."""
    clock = time.perf_counter
    pt = dict.fromkeys(range(phases), 0.0)
    reps = 20000
    t0 = clock()
    for _ in range(reps):
        a = clock()
        for k in range(phases):
            b = clock()
            pt[k] += b - a
            a = b
    t_with = clock() - t0
    t0 = clock()
    for _ in range(reps):
        for k in range(phases):
            pass
    t_loop = clock() - t0
    return max(t_with - t_loop, 0.0) / reps


# ---------------------------------------------------------------------------
# one particle count


def _quantiles(x):
    x = np.asarray(x, float)
    return dict(median=float(np.median(x)), min=float(x.min()), max=float(x.max()),
                q1=float(np.percentile(x, 25)), q3=float(np.percentile(x, 75)))


def _jit_misses(passes) -> int:
    total = 0
    for p in passes.values():
        stats = getattr(p, "stats", None)
        if stats is not None:
            total += sum(stats.cache_misses.values())
    return total


def _time_output(sim, frames: int) -> float:
    """Median seconds of Writer.write_frame (with its checkpoint) for this state,
    to a temporary file with the scene's output settings."""
    from ..io.writer import Writer

    with tempfile.TemporaryDirectory(prefix="sphsim-bench-") as d:
        w = Writer.create(Path(d) / "bench.h5", sim, overwrite=True)
        times = []
        try:
            for _ in range(frames + 1):
                t0 = time.perf_counter()
                w.write_frame(sim)
                times.append(time.perf_counter() - t0)
        finally:
            w.close("complete", "", sim)
    return float(np.median(times[1:] if len(times) > 1 else times))


class _Timing:
    """Blocks of steps from one saved state, timed from outside and per phase."""

    def __init__(self, sim):
        self.sim = sim
        (self.walls, self.inner, self.phases, self.sims, self.pairs, self.untimed,
         self.builds) = ([] for _ in range(7))

    def first_steps(self):
        clock = time.perf_counter
        sim = self.sim
        misses0 = _jit_misses(sim.stepper.passes)
        t0 = clock()
        sim.advance()  # the first step: JIT compile, or load from the disk cache
        first = clock() - t0
        compiled = _jit_misses(sim.stepper.passes) > misses0
        one = []
        for _ in range(3):
            t0 = clock()
            sim.advance()
            one.append(clock() - t0)
        return first, compiled, float(np.median(one))

    def block(self, state, steps, max_wall=math.inf) -> int:
        """Run `steps` steps from `state` (fewer if they take over max_wall seconds: a
        busy machine); returns how many ran."""
        clock = time.perf_counter
        sim, st = self.sim, self.sim.stepper
        sim.set_state(state)
        for k in st.phase_time:
            st.phase_time[k] = 0.0
        sim.wall_steps = 0.0
        b0 = st.builds
        t_sim = sim.time
        t0 = clock()
        done = 0
        while done < steps:
            sim.advance()
            done += 1
            if clock() - t0 > max_wall:
                break
        wall = clock() - t0
        steps = done
        self.walls.append(wall / steps)
        self.inner.append(sim.wall_steps / steps)
        self.phases.append({k: v / steps for k, v in st.phase_time.items()})
        self.sims.append((sim.time - t_sim) / wall)
        self.pairs.append(int(st.neighbour_counts().sum()))
        self.builds.append(st.builds - b0)
        return steps

    def rebuild_interval(self, state, max_steps, max_wall) -> tuple[int, bool]:
        """Untimed, from `state`: the steps the list built at its first step serves
        before the next build (a continuing run's steps per build from here). Returns
        (steps, True), or (steps run, False) when no second build came within max_steps
        steps or max_wall seconds."""
        clock = time.perf_counter
        sim, st = self.sim, self.sim.stepper
        sim.set_state(state)
        b0 = st.builds
        t0 = clock()
        k = 0
        while k < max_steps and clock() - t0 <= max_wall:
            sim.advance()
            k += 1
            if st.builds - b0 >= 2:
                return k - 1, True
        return k, False

    def block_untimed(self, state, steps):
        clock = time.perf_counter
        sim, st = self.sim, self.sim.stepper
        sim.set_state(state)
        rule = sim._dt_rule
        t0 = clock()
        for _ in range(steps):
            _step_untimed(st, rule)
        self.untimed.append((clock() - t0) / steps)

    def coverage(self) -> float:
        """Sum of the phase times / the whole step: the median over the blocks, so that
        one block a busy machine interrupted between two clock reads does not set it."""
        r = [sum(ph.values()) / w for ph, w in zip(self.phases, self.inner) if w > 0]
        return float(np.median(r)) if r else float("nan")

    def phase_ms(self, name) -> float:
        return float(np.median([ph.get(name, 0.0) for ph in self.phases])) * 1e3


def bench_point(sc, requested: int, *, steps: int | None, repeat: int, min_time: float,
                output_frames: int = 3, overhead: bool = True, phased: bool = True,
                start_time: float = 0.0, log=None) -> dict:
    """Time one scene (already resized). Returns one row (see docs/benchmarks.md).

    The production step (four fused phases) gives the speed. The same steps from
    the same state run, block by block interleaved with it so that both see the
    same machine, without the phase clocks (the A/B check of their cost) and
    with the paper's seven separate phases (Simulation(phased=True), the
    per-phase breakdown). Ratios are medians of the per-block ratios."""
    from ..errors import UnstableError
    from ..solver.simulation import Simulation

    gc.collect()
    rss0 = _rss()
    sim = Simulation(sc)
    st = sim.stepper
    n = sim.n
    row: dict = dict(particles_requested=requested, particles=n,
                     precision=sc["scene.precision"], dim=sc.dim, unstable="")
    tm = _Timing(sim)
    tp = None
    try:
        first, compiled, one = tm.first_steps()
        while sim.time < start_time:  # untimed: the blocks then time a flowing state
            sim.advance()
        row["start_time_s"] = sim.time
        row["first_step_s"] = first
        row["jit"] = "compiled" if compiled else "ready"
        row["alloc_bytes_per_particle"] = st.bytes_allocated() / n
        rss1 = _rss()
        row["rss_growth_bytes_per_particle"] = (rss1 - rss0) / n
        state = sim.get_state()
        if steps is None:
            steps = int(min(max(math.ceil(min_time / max(one, 1e-6)), MIN_BLOCK), MAX_BLOCK))
            # each block starts from the saved state, so with a list build: a block
            # shorter than the list lasts from there would count more builds than a
            # continuing run makes; blocks of whole rebuild intervals count as many
            life, found = tm.rebuild_interval(state, MAX_BLOCK, PROBE_WALL)
            row["rebuild_interval"] = life if found else float("nan")
            life = max(life, 1)
            steps = min(life * -(-steps // life), max(MAX_BLOCK, life))
        check = overhead and untimed_matches(sim)
        if phased:
            simp = Simulation(sc, phased=True)
            tp = _Timing(simp)
            row["phased_first_step_s"] = tp.first_steps()[0]
            simp.set_state(state)
        cap = 10 * max(min_time, steps * one)  # a block that overruns this much is cut short
        ran = []
        for _ in range(repeat):
            k = tm.block(state, steps, cap)
            ran.append(k)
            if check:  # the same steps from the same state, without the phase clocks
                tm.block_untimed(state, k)
            if tp is not None:
                tp.block(state, k)
    except UnstableError as e:
        row["unstable"] = str(e)[:300]
        if log:
            log(f"  {n}: unstable ({e})")
        return _fill_missing(row)
    row["steps"], row["repeat"] = int(np.median(ran)), repeat
    q = _quantiles(tm.walls)
    ms = q["median"] * 1e3
    row.update(ms_per_step=ms, ms_min=q["min"] * 1e3, ms_max=q["max"] * 1e3,
               ms_q1=q["q1"] * 1e3, ms_q3=q["q3"] * 1e3)
    row["compile_s"] = max(first - q["median"], 0.0)
    row["steps_per_s"] = 1e3 / ms
    row["particle_steps_per_s"] = n * 1e3 / ms
    p = float(np.median(tm.pairs))
    row["pair_interactions_per_s"] = p * 1e3 / ms
    row["mean_neighbours"] = p / n
    row["sim_s_per_wall_s"] = float(np.median(tm.sims))
    row["steps_per_build"] = float(np.sum(ran) / max(np.sum(tm.builds), 1))
    row["dt_s"] = float(sim.last_dt)
    fused = tuple(st.phase_time)
    for k in fused:
        row[f"fused_{k}_ms"] = tm.phase_ms(k)
    row["step_ms"] = float(np.median(tm.inner)) * 1e3
    row["fused_coverage"] = tm.coverage()
    row["clock_cost_pct"] = 100 * clock_cost_s(len(fused)) / float(np.median(tm.inner))
    if tm.untimed:
        row["untimed_ms_per_step"] = float(np.median(tm.untimed)) * 1e3
        row["timer_overhead_pct"] = 100 * (float(np.median(np.divide(tm.inner, tm.untimed))) - 1)
    if tp is not None:
        total = 0.0
        for k in PHASES:
            row[f"{k}_ms"] = tp.phase_ms(k)
            total += row[f"{k}_ms"]
        row["phase_sum_ms"] = total
        row["phased_step_ms"] = float(np.median(tp.inner)) * 1e3
        row["phase_coverage"] = tp.coverage()
        row["phased_ms_per_step"] = float(np.median(tp.walls)) * 1e3
        row["phased_slowdown"] = float(np.median(np.divide(tp.walls, tm.walls)))
        row["phased_clock_cost_pct"] = 100 * clock_cost_s(len(PHASES)) / float(np.median(tp.inner))
        del simp, tp
    # output: the scene's writer settings; per frame, and per step at the scene's frame interval
    out_s = _time_output(sim, output_frames) if output_frames > 0 else float("nan")
    row["output_ms_per_frame"] = out_s * 1e3
    row["output_ms"] = out_s * 1e3 / max(sc["output.interval"] / max(row["dt_s"], 1e-300), 1.0)
    row["rss_mb"] = _rss() / 2**20
    row["peak_rss_mb"] = _peak_rss() / 2**20
    del sim, st, tm
    gc.collect()
    return _fill_missing(row)


_TEXT_COLS = ("jit", "unstable", "precision")


def _fill_missing(row: dict) -> dict:
    for col in columns():
        row.setdefault(col, "" if col in _TEXT_COLS else float("nan"))
    return row


def columns() -> list[str]:
    """The CSV / JSON row keys, in order (documented in docs/benchmarks.md)."""
    return (["particles_requested", "particles", "threads", "precision", "dim", "steps", "repeat",
             "jit_compile_s", "first_step_s", "compile_s", "jit", "ms_per_step", "ms_min", "ms_max", "ms_q1",
             "ms_q3", "steps_per_s", "particle_steps_per_s", "pair_interactions_per_s",
             "mean_neighbours", "sim_s_per_wall_s", "steps_per_build", "rebuild_interval", "start_time_s",
             "dt_s"]
            + [f"fused_{k}_ms" for k in FUSED_PHASES]
            + ["step_ms", "fused_coverage", "untimed_ms_per_step", "timer_overhead_pct",
               "clock_cost_pct"]
            + [f"{k}_ms" for k in PHASES]
            + ["output_ms", "output_ms_per_frame", "phase_sum_ms", "phased_step_ms",
               "phase_coverage", "phased_ms_per_step", "phased_slowdown", "phased_clock_cost_pct",
               "phased_first_step_s",
               "alloc_bytes_per_particle", "rss_growth_bytes_per_particle", "rss_mb",
               "peak_rss_mb", "unstable"])


def fit_exponent(ns, ms) -> float:
    """Least-squares slope p of log(ms/step) against log(N)."""
    x, y = np.log(np.asarray(ns, float)), np.log(np.asarray(ms, float))
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2 or np.ptp(x[ok]) == 0:
        return float("nan")
    return float(np.polyfit(x[ok], y[ok], 1)[0])


# ---------------------------------------------------------------------------
# writing results


def _open_out(path: str):
    return (sys.stdout, False) if path == "-" else (open(path, "w", newline=""), True)


def write_csv(rows: list[dict], path: str, cols: list[str]) -> None:
    f, close = _open_out(path)
    try:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt_csv(r.get(k, "")) for k in cols})
    finally:
        if close:
            f.close()


def _fmt_csv(v):
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.6g}"
    return v


def _json_clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (np.floating,)):
        return _json_clean(float(v))
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, dict):
        return {k: _json_clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_clean(x) for x in v]
    return v


def write_json(doc: dict, path: str) -> None:
    f, close = _open_out(path)
    try:
        json.dump(_json_clean(doc), f, indent=1)
        f.write("\n")
    finally:
        if close:
            f.close()


# ---------------------------------------------------------------------------
# terminal tables


def _si(v: float) -> str:
    if not isinstance(v, (int, float)) or not math.isfinite(v):
        return "-"
    for unit, div in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(v) >= div:
            return f"{v / div:.3g}{unit}"
    return f"{v:.3g}"


def _f(v, fmt: str) -> str:
    return format(v, fmt) if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def _ok(rows):
    return [r for r in rows if not r.get("unstable")]


def speed_table(rows: list[dict]) -> str:
    head = (f"{'N':>9} {'thr':>3} {'steps':>5} {'ms/step':>9} {'min..max':>17} {'steps/s':>8} "
            f"{'part-st/s':>9} {'pairs/s':>8} {'nbrs':>5} {'sim s/s':>8} {'1st step':>9} "
            f"{'B/part':>6} {'RSS B/p':>7} {'RSS MB':>7}")
    lines = ["production step (fused passes): median over repeats", head]
    for r in rows:
        if r.get("unstable"):
            lines.append(f"{r['particles']:>9,} {r.get('threads', ''):>3} UNSTABLE: {r['unstable']}")
            continue
        spread = f"{r['ms_min']:.3g}..{r['ms_max']:.3g}"
        lines.append(
            f"{r['particles']:>9,} {r['threads']:>3} {r['steps']:>5} {r['ms_per_step']:>9.3f} "
            f"{spread:>17} {r['steps_per_s']:>8.1f} {_si(r['particle_steps_per_s']):>9} "
            f"{_si(r['pair_interactions_per_s']):>8} {r['mean_neighbours']:>5.1f} "
            f"{r['sim_s_per_wall_s']:>8.3g} {r['first_step_s']:>7.2f} s "
            f"{r['alloc_bytes_per_particle']:>6.0f} {r['rss_growth_bytes_per_particle']:>7.0f} "
            f"{r['rss_mb']:>7.0f}")
    lines.append("1st step: this count's first step (after the JIT warm-up, printed below); "
                 "B/part: bytes the stepper allocates per particle; RSS B/p: resident-memory "
                 "growth per particle")
    return "\n".join(lines)


def fused_table(rows: list[dict]) -> str:
    head = (f"{'N':>9} {'thr':>3} " + " ".join(f"{k:>8}" for k in FUSED_PHASES)
            + f" {'sum/step':>8} {'clocks':>7} {'A/B':>7}")
    lines = ["production step phases, ms/step", head]
    for r in _ok(rows):
        lines.append(f"{r['particles']:>9,} {r['threads']:>3} "
                     + " ".join(f"{_f(r[f'fused_{k}_ms'], '8.3f'):>8}" for k in FUSED_PHASES)
                     + f" {_f(100 * r['fused_coverage'], '7.1f'):>7}% "
                       f"{_f(r['clock_cost_pct'], '6.3f'):>6}% {_pct(r['timer_overhead_pct']):>7}")
    lines.append("sum/step: phase sum / whole step; clocks: measured cost of the phase clock "
                 "reads / step; A/B: step with the clocks vs the same passes without them "
                 "(median of interleaved blocks; machine noise included)")
    return "\n".join(lines)


def phase_table(rows: list[dict]) -> str:
    short = dict(pressure="press", pressure_force="p_force", viscosity_force="v_force",
                 gravity="gravity")
    head = (f"{'N':>9} {'thr':>3} " + " ".join(f"{short.get(k, k):>8}" for k in PHASES)
            + f" {'output':>8} {'out/frm':>8} {'sum/step':>8} {'x prod':>6}")
    lines = ["the paper's phases (separate passes), ms/step", head]
    for r in _ok(rows):
        lines.append(
            f"{r['particles']:>9,} {r['threads']:>3} "
            + " ".join(f"{_f(r[f'{k}_ms'], '8.3f'):>8}" for k in PHASES)
            + f" {_f(r['output_ms'], '8.3f'):>8} {_f(r['output_ms_per_frame'], '8.2f'):>8} "
              f"{_f(100 * r['phase_coverage'], '7.1f'):>7}% {_f(r['phased_slowdown'], '6.2f'):>6}")
    lines.append("output: the writer (Writer.write_frame with its checkpoint) per step at the "
                 "scene's frame interval; out/frm: per frame; sum/step: phase sum / whole phased "
                 "step; x prod: phased step / production step")
    return "\n".join(lines)


def _pct(v) -> str:
    return "-" if not isinstance(v, (int, float)) or not math.isfinite(v) else f"{v:+.1f}%"


def paper_table(rows: list[dict]) -> str:
    """Our phase times in ticks next to the paper's Figures 3-4 (1 tick = 1e-5 ms)."""
    by_req = {}
    for r in _ok(rows):
        if r["particles_requested"] in PAPER_TICKS and math.isfinite(r.get("density_ms", math.nan)):
            by_req.setdefault(r["particles_requested"], r)  # the first thread count
    if not by_req:
        return ""
    cols = list(PAPER_PHASES)
    lines = ["the paper's phases in ticks (1 tick = 1e-5 ms): sphsim / Zhang 2024 Figs. 3-4 "
             "(paper / sphsim)",
             f"{'N':>6} {'(exact)':>7} " + " ".join(f"{k:>22}" for k in cols + ["sum"])]
    for req, r in sorted(by_req.items()):
        pap = PAPER_TICKS[req]
        cells, s_ours, s_pap = [], 0.0, 0.0
        for k in cols:
            ours = sum(r[f"{u}_ms"] for u in PAPER_PHASES[k]) / TICK_MS
            p = pap[k]
            s_ours += ours
            s_pap += p
            cells.append(f"{ours:.0f}/{p:.0f} ({p / ours:.2g}x)" if ours > 0 else f"-/{p:.0f}")
        cells.append(f"{s_ours:.0f}/{s_pap:.0f} ({s_pap / s_ours:.2g}x)")
        lines.append(f"{req:>6} {r['particles']:>7} " + " ".join(f"{c:>22}" for c in cells))
    lines.append("the paper's 'Neighbour Search' is its fused search + density, sphsim's lists "
                 "and density; its 'Particle Update' sphsim's update, walls and watch. The paper "
                 "says 1 tick = 1e-5 ms; a .NET Stopwatch tick is usually 100 ns = 1e-4 ms, which "
                 "would make the paper's times 10x longer.")
    return "\n".join(lines)


def fit_text(fit: dict) -> str:
    parts = []
    for t, f in fit.items():
        parts.append(f"{t} thread(s): p = {_f(f['p'], '.3f')} over N = {f['n_min']:,}..{f['n_max']:,}"
                     + (f" (N >= {f['n_upper_from']:,}: p = {_f(f['p_upper'], '.3f')})"
                        if math.isfinite(f.get("p_upper", math.nan)) else ""))
    return "growth exponent of ms/step ~ N^p (least squares on log-log): " + "; ".join(parts)


def machine_text(m: dict) -> str:
    return (f"machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), numba "
            f"{m['numba_version']} ({m['threading_layer']} threads, up to {m['max_threads']}), "
            f"numpy {m['numpy_version']}, Python {m['python_version']}, sphsim {m['sphsim_version']}")


# ---------------------------------------------------------------------------
# plots


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _log_labels(axis) -> None:
    """Labels at 1, 2 and 5 x 10^k on a log axis (matplotlib's default labels only the
    powers of ten, often one or two across a panel)."""
    from matplotlib.ticker import LogFormatterSciNotation, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(LogFormatterSciNotation(labelOnlyBase=False,
                                                     minor_thresholds=(np.inf, np.inf)))
    axis.set_minor_locator(LogLocator(base=10, subs=np.arange(2, 10) * 1.0))
    axis.set_minor_formatter(NullFormatter())


def plot_speed(rows: list[dict], path: str, fit: dict, title: str) -> None:
    plt = _plt()
    fig = speed_figure(rows, fit, title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def speed_figure(rows: list[dict], fit: dict, title: str):
    """The speed plot: steps/s against N with the fit, and the separately timed phases of
    the paper stacked, with the production step's own ms/step over them (the phased run
    times each phase apart, with its own overheads, so the stack is not the real step)."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.8))
    by_t: dict = {}
    for r in _ok(rows):
        by_t.setdefault(r["threads"], []).append(r)
    for t, rs in by_t.items():
        ns = np.array([r["particles"] for r in rs], float)
        sps = np.array([r["steps_per_s"] for r in rs])
        lo = 1e3 / np.array([r["ms_max"] for r in rs])
        hi = 1e3 / np.array([r["ms_min"] for r in rs])
        a1.errorbar(ns, sps, yerr=[sps - lo, hi - sps], marker="o", ms=4, capsize=2,
                    label=f"{t} thread{'s' if t != 1 else ''}")
        p = fit.get(str(t), {}).get("p", math.nan)
        if math.isfinite(p) and len(ns) > 1:
            c = np.exp(np.mean(np.log(sps) + p * np.log(ns)))
            xs = np.geomspace(ns.min(), ns.max(), 50)
            # the axis is steps/s, so the line is N^-p (ms/step ~ N^p)
            a1.plot(xs, c * xs ** -p, "--", lw=1, color="gray")
            a1.text(xs[25], c * xs[25] ** -p * 1.15, f"steps/s ~ N^-{p:.2f} (ms/step ~ N^{p:.2f})",
                    fontsize=8, color="gray")
    a1.set_xscale("log")
    a1.set_yscale("log")
    _log_labels(a1.xaxis)
    _log_labels(a1.yaxis)
    a1.set_xlabel("particles N")
    a1.set_ylabel("steps / s (the paper's frame rate)")
    a1.set_title("production step (median; bars: min..max over repeats)", fontsize=9)
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=8)
    if by_t:
        t0 = next(iter(by_t))
        rs = [r for r in by_t[t0] if math.isfinite(r.get("density_ms", math.nan))]
        if rs:
            ns = np.array([r["particles"] for r in rs], float)
            names = list(PHASES)  # (the writer's time is not part of a step)
            ys = np.nan_to_num(np.array([[r[f"{k}_ms"] for r in rs] for k in names]))
            a2.stackplot(ns, ys, labels=[f"{k} (timed apart)" for k in names], alpha=0.85)
            a2.plot(ns, [r["ms_per_step"] for r in rs], "k-o", ms=3, lw=1.5,
                    label="production step (fused passes)")
            if ns.max() / ns.min() > 20:
                a2.set_xscale("log")
                _log_labels(a2.xaxis)
            a2.set_xlabel("particles N")
            a2.set_ylabel("ms / step")
            a2.set_title(f"the paper's phases timed apart, stacked, and the real step "
                         f"({t0} thread{'s' if t0 != 1 else ''})", fontsize=9)
            a2.legend(fontsize=7, loc="upper left")
            a2.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------
# accuracy


# One knob at a time away from each reference scene's defaults. Values are either
# absolute ("=") or factors of the scene's own value ("x").
ACCURACY_KNOBS = [
    ("time.cfl", "=", [0.1, 0.25, 0.4, 0.6]),
    ("time.dt", "xdt", [0.5, 1.5]),  # a fixed dt of that many times the default's first CFL step
    ("fluid.spacing", "x", [2.0, 4 / 3, 2 / 3]),
    ("fluid.h_ratio", "=", [1.5, 2.0, 2.5, 3.0]),
    ("eos.sound_speed", "x", [0.5, 2.0]),
    ("scene.precision", "=", ["float32", "float64"]),
    ("kernel.density", "=", list(KERNELS.names())),
    ("kernel.gradient", "=", ["density", "spiky", "spiky_paper"]),
]
QUICK_KNOBS = [("time.cfl", "=", [0.5]), ("fluid.spacing", "x", [2.0])]  # no new compilation
PROBLEMS = ("tank2d", "martin_moyce_2d")
QUICK_DURATION = {"tank2d": 0.1, "tank3d": 0.05, "martin_moyce_2d": 0.1, "martin_moyce_3d": 0.05}

#: The error each problem is judged by (lower is better) and the other errors reported.
REPORTED = {"tank": ["p_rms", "p_bottom", "rho_max_err", "drift_rms", "surface_drop"],
            "martin_moyce": ["front_rms", "front_rel_rms", "height_rms", "height_rel_rms",
                             "front_points", "height_points"]}
BOOKKEEPING = ["mass_error", "energy_growth", "momentum_drift"]


def accuracy_points(problems, knobs) -> list[dict]:
    """The sweep: the shipped defaults, then one knob at a time. Each point maps a
    problem name to its `table.key=value` overrides (a knob value equal to a
    scene's own is dropped for that scene)."""
    from ..scene.loader import load_scene
    from ..solver.simulation import Simulation

    base = {p: load_scene(configs_dir() / f"{p}.toml") for p in problems}
    points = [dict(label="defaults", knob="defaults", value="", overrides={p: [] for p in problems})]
    for key, mode, values in knobs:
        for v in values:
            ov = {}
            for p, sc in base.items():
                if mode == "=":
                    val = v
                    same = sc[key] == v if key != "fluid.h_ratio" else abs(sc[key] - v) < 1e-9
                elif mode == "x":
                    val = sc[key] * v
                    same = abs(v - 1) < 1e-12
                else:  # "xdt": a fixed step of v x the scene's first CFL step
                    sim = Simulation(sc)
                    g = float(np.linalg.norm(sc["gravity.g"]))
                    val = v * min(sim.dt_limits(g * g, 0.0).smallest(), sc["time.dt_max"])
                    same = False
                if same:
                    continue
                txt = f'"{val}"' if isinstance(val, str) else repr(float(val))
                ov[p] = [f"{key}={txt}"]
            if not ov:
                continue
            shown = str(v) if mode == "=" else (f"x{v:.3g}" if mode == "x" else f"{v:g} x CFL dt")
            points.append(dict(label=f"{key}={shown}", knob=key, value=shown, overrides=ov))
    return points


def pareto_mask(cost, err) -> np.ndarray:
    """True where no other point is at least as good in both and better in one."""
    cost, err = np.asarray(cost, float), np.asarray(err, float)
    ok = np.isfinite(cost) & np.isfinite(err)
    mask = np.zeros(cost.size, bool)
    for i in np.flatnonzero(ok):
        dom = ok & (cost <= cost[i]) & (err <= err[i]) & ((cost < cost[i]) | (err < err[i]))
        mask[i] = not dom.any()
    return mask


def run_accuracy(problems, knobs, duration: dict | None, log=None, cluster=None) -> list[dict]:
    # each (point, problem) is one call through `sphsim sweep`'s machinery (sweep.engine): in
    # this process one after another (cluster None), or one Dask task each on a cluster
    from ..sweep.engine import execute
    from ..sweep.task import reference_call

    points = accuracy_points(problems, knobs)
    calls = [(k, p) for k, pt in enumerate(points) for p in problems if p in pt["overrides"]]
    items = [dict(problem=p, overrides=points[k]["overrides"][p],
                  duration=None if duration is None else duration.get(p),
                  threads=cluster.threads if cluster is not None else None) for k, p in calls]
    results: dict = {}

    def done(i, res, err):
        results[calls[i]] = (res, err)
        k, p = calls[i]
        if log and err is None:
            log(f"  [{k + 1}/{len(points)}] {points[k]['label']:<34} {p:<16} "
                f"{res['call_s']:6.1f} s" + ("  UNSTABLE" if res.get("unstable") else ""))

    execute(cluster, reference_call, items, done, prefix="sphsim-accuracy")
    for res, err in results.values():
        if err is not None:
            raise err
    rows = []
    for k, pt in enumerate(points):
        row = dict(point=pt["label"], knob=pt["knob"], value=pt["value"])
        for p in problems:
            if p not in pt["overrides"]:
                row[f"{p}.skipped"] = 1.0
                continue
            res = results[(k, p)][0]
            for key, v in res.items():
                if key not in ("message", "call_s"):
                    row[f"{p}.{key}"] = v
            if res.get("unstable"):
                row[f"{p}.message"] = res.get("message", "")
        rows.append(row)
    _score(rows, problems)
    return rows


def _score(rows: list[dict], problems) -> None:
    """Adds per problem: error (the mean of its PRIMARY errors; inf when unstable),
    work (steps x particles, a cost free of machine noise) and the Pareto flags
    against wall time and against work; overall: score (mean over problems of error /
    the defaults' error), wall_s and work (sums over problems) and their flags."""
    base = rows[0]
    for r in rows:
        r["wall_s"], r["work"] = 0.0, 0.0
        ratios = []
        for p in problems:
            if r.get(f"{p}.skipped"):  # the knob value is this scene's own: the defaults' run
                r.update({k: v for k, v in base.items() if k.startswith(f"{p}.")})
            keys = PRIMARY[p]
            unstable = bool(r.get(f"{p}.unstable"))
            e = float("inf") if unstable else float(np.mean([r.get(f"{p}.{k}", math.nan) for k in keys]))
            r[f"{p}.error"] = e
            r[f"{p}.work"] = r.get(f"{p}.steps", math.nan) * r.get(f"{p}.particles", math.nan)
            r["wall_s"] += r.get(f"{p}.wall_s", math.nan)
            r["work"] += r[f"{p}.work"]
            b = float(np.mean([base.get(f"{p}.{k}", math.nan) for k in keys]))
            ratios.append(e / b if b > 0 else math.nan)
        r["score"] = float(np.mean(ratios))
    for tag, err in [("", "score")] + [(f"{p}.", f"{p}.error") for p in problems]:
        for cost, flag in (("wall_s", "pareto"), ("work", "pareto_work")):
            m = pareto_mask([r[f"{tag}{cost}"] for r in rows], [r[err] for r in rows])
            for r, f in zip(rows, m):
                r[f"{tag}{flag}"] = bool(f)


def accuracy_columns(problems) -> list[str]:
    """The accuracy CSV / JSON row keys, in order (documented in docs/benchmarks.md)."""
    cols = ["point", "knob", "value", "score", "wall_s", "work", "pareto", "pareto_work"]
    for p in problems:
        fam = "tank" if p.startswith("tank") else "martin_moyce"
        cols += [f"{p}.{k}" for k in ["error", "wall_s", "work", "pareto", "pareto_work",
                                      "compile_s", "steps", "particles", "unstable"]
                 + REPORTED[fam] + BOOKKEEPING]
    return cols


def _flags(r, tag="") -> str:
    return ("*" if r[f"{tag}pareto"] else " ") + ("w" if r[f"{tag}pareto_work"] else " ")


def accuracy_table(rows: list[dict], problems) -> str:
    head = f"{'point':<30} {'score':>6} {'wall s':>7} {'Mwork':>7} {'front':>5}"
    for p in problems:
        head += f" | {p:>16} {'wall s':>7} {'Mwork':>7} {'front':>5}"
    lines = [head]
    for r in rows:
        s = (f"{r['point']:<30} {_f(r['score'], '6.3g'):>6} {_f(r['wall_s'], '7.2f'):>7} "
             f"{_f(r['work'] / 1e6, '7.2f'):>7} {_flags(r):>5}")
        for p in problems:
            e = r[f"{p}.error"]
            et = "UNSTABLE" if math.isinf(e) else _f(e, ".4g")
            s += (f" | {et:>16} {_f(r[f'{p}.wall_s'], '7.2f'):>7} "
                  f"{_f(r[f'{p}.work'] / 1e6, '7.2f'):>7} {_flags(r, p + '.'):>5}")
        lines.append(s)
    errs = "; ".join(f"{p}: {' and '.join(PRIMARY[p])}" + (" (mean)" if len(PRIMARY[p]) > 1 else "")
                     for p in problems)
    lines.append(f"error (columns under each problem) = {errs}. score = mean over the problems of "
                 "error / the defaults' error. wall s: run time without compilation; Mwork: "
                 "million particle-steps. front: * on the Pareto front against wall time, w "
                 "against work (no other point is both cheaper and more accurate)")
    return "\n".join(lines)


def bookkeeping_table(rows: list[dict], problems) -> str:
    short = dict(mass_error="mass", energy_growth="E growth", momentum_drift="P drift")
    head = f"{'point':<30} " + " | ".join(
        f"{p:>16} " + " ".join(f"{short[k]:>9}" for k in BOOKKEEPING) for p in problems)
    lines = [head]
    for r in rows:
        lines.append(f"{r['point']:<30} " + " | ".join(
            f"{'':>16} " + " ".join(f"{_f(r.get(f'{p}.{k}', math.nan), '9.3g'):>9}"
                                    for k in BOOKKEEPING) for p in problems))
    return "\n".join(lines)


def defaults_verdict(rows: list[dict], problems) -> str:
    """Whether the defaults lie on the Pareto front, and which points beat them."""
    base = rows[0]
    out = []
    for tag, err in [("", "score")] + [(f"{p}.", f"{p}.error") for p in problems]:
        name = tag[:-1] or "overall (score)"
        for cost, flag, unit in (("wall_s", "pareto", "s"), ("work", "pareto_work", "particle-steps")):
            c, e = f"{tag}{cost}", err
            if base[f"{tag}{flag}"]:
                out.append(f"{name}, against {cost}: the defaults are on the Pareto front")
                continue
            better = [r for r in rows[1:] if r[c] <= base[c] and r[e] <= base[e]]
            best = min(better, key=lambda r: (r[e], r[c]))
            out.append(f"{name}, against {cost}: the defaults are dominated by "
                       f"{', '.join(r['point'] for r in better)}; e.g. {best['point']}: "
                       f"{best[c] / base[c]:.2g}x the cost, error {best[e]:.3g} vs {base[e]:.3g}")
    return "\n".join(out)


def plot_accuracy(rows: list[dict], problems, path: str, title: str) -> None:
    plt = _plt()
    fig = accuracy_figure(rows, problems, title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def accuracy_figure(rows: list[dict], problems, title: str):
    """Error against wall time per problem and overall, the Pareto front as a staircase
    (to the right edge, so a front of one point shows too)."""
    plt = _plt()

    panels = [("overall", "wall_s", "score", "score (error / defaults' error)")] + [
        (p, f"{p}.wall_s", f"{p}.error", " + ".join(PRIMARY[p]) + (" (mean)" if len(PRIMARY[p]) > 1 else ""))
        for p in problems]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4.6))
    axes = np.atleast_1d(axes)
    knobs = sorted({r["knob"] for r in rows})
    colours = {k: plt.cm.tab10(i % 10) for i, k in enumerate(knobs)}
    for ax, (tag, cost, err, ylab) in zip(axes, panels):
        flag = "pareto" if tag == "overall" else f"{tag}.pareto"
        xs = np.array([r[cost] for r in rows], float)
        ys = np.array([r[err] for r in rows], float)
        fin = np.isfinite(xs) & np.isfinite(ys) & (ys > 0)
        for r, x, y, ok in zip(rows, xs, ys, fin):
            if not ok:
                continue
            is_def = r["knob"] == "defaults"
            ax.scatter([x], [y], s=80 if is_def else 30, marker="*" if is_def else "o",
                       color="black" if is_def else colours[r["knob"]], zorder=3,
                       edgecolors="red" if r[flag] else "none", linewidths=1.2)
            label = "defaults" if is_def else f"{r['knob'].split('.')[-1]}={r['value']}"
            ax.annotate(label, (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points")
        front = [i for i, r in enumerate(rows) if r[flag] and fin[i]]
        front.sort(key=lambda i: xs[i])
        if front:
            fx = list(xs[front]) + [max(xs[fin].max() * 1.5, xs[front][-1] * 1.5)]
            fy = list(ys[front]) + [ys[front][-1]]
            ax.step(fx, fy, where="post", color="red", lw=1, label="Pareto front", zorder=2)
        ax.set_xscale("log")
        _log_labels(ax.xaxis)
        if fin.any() and ys[fin].max() / max(ys[fin].min(), 1e-300) > 10:
            ax.set_yscale("log")
            _log_labels(ax.yaxis)
        ax.set_xlabel("wall time [s] (compilation excluded)")
        ax.set_ylabel(ylab)
        ax.set_title(tag, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    handles = [plt.Line2D([], [], marker="o", ls="", color=colours[k], label=k) for k in knobs
               if k != "defaults"]
    handles += [plt.Line2D([], [], marker="*", ls="", color="black", ms=10, label="defaults"),
                plt.Line2D([], [], color="red", label="Pareto front")]
    axes[0].legend(handles=handles, fontsize=6, loc="best")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------
# the command


def warm_up(base, n: int, phased: bool) -> dict:
    """Compile (or load from numba's cache) the passes on a small copy of the scene,
    so that the JIT's time and memory stay out of every timed row."""
    from ..solver.simulation import Simulation

    sc, exact = resize_scene(base, n)
    out = dict(particles=exact)
    misses = 0
    procs = 1
    for key, ph in (("production_s", False), ("phased_s", True)):
        if ph and not phased:
            continue
        sim = Simulation(sc, phased=ph)
        m0 = _jit_misses(sim.stepper.passes)
        t0 = time.perf_counter()
        sim.advance()  # (with a cold cache: compiled over several processes, precompile.py)
        out[key] = time.perf_counter() - t0
        misses += _jit_misses(sim.stepper.passes) - m0
        procs = max(procs, sim.stepper.compile_report["processes"])
    out["compile_processes"] = procs
    out["how"] = ((f"compiled in {procs} processes" if procs > 1 else "compiled") if misses
                  else "loaded from numba's cache or already compiled")
    return out


def _fits(rows: list[dict]) -> dict:
    fit = {}
    by_t: dict = {}
    for r in _ok(rows):
        by_t.setdefault(r["threads"], []).append(r)
    for t, rs in by_t.items():
        ns = [r["particles"] for r in rs]
        ms = [r["ms_per_step"] for r in rs]
        f = dict(p=fit_exponent(ns, ms), n_min=min(ns), n_max=max(ns), points=len(ns))
        if len(ns) >= 6:  # the upper half, where fixed per-step costs matter least
            cut = sorted(ns)[len(ns) // 2]
            up = [(n, m) for n, m in zip(ns, ms) if n >= cut]
            f.update(p_upper=fit_exponent(*zip(*up)), n_upper_from=cut)
        fit[str(t)] = f
    return fit


def _emit(text: str, to_stderr: bool) -> None:
    click.echo(text, err=to_stderr)


def _check_out(path: str | None, what: str) -> None:
    if path and path != "-":
        folder = Path(path).resolve().parent
        if not folder.is_dir():
            raise click.BadParameter(f"{path}: the folder {folder} does not exist", param_hint=what)


@click.command("bench", context_settings=HELP)
@click.option("--particles", "-n", "counts", type=CountsType(), default="500..10000",
              show_default=True,
              help="Particle counts: A..B (step 500, as the paper's Section 4.3), A..B:STEP, "
                   "A..B*FACTOR (geometric, e.g. 1e3..1e6*10), or a comma list (500,1k,2.5k,1M).")
@click.option("--scene", type=click.Path(dir_okay=False),
              help="Scene to resize to each count (default: the built-in dam break).")
@click.option("--set", "overrides", multiple=True, metavar="TABLE.KEY=VALUE",
              help="Override a scene parameter before resizing (repeatable).")
@click.option("--steps", type=click.IntRange(1, None),
              help=f"Steps per timed block (default: enough for --min-time, {MIN_BLOCK}..{MAX_BLOCK}, "
                   "and a whole number of the lists' rebuild intervals).")
@click.option("--min-time", type=click.FloatRange(0, None, min_open=True), default=0.3,
              show_default=True, help="Seconds per timed block when --steps is not given.")
@click.option("--start-time", type=click.FloatRange(0, None), default=0.0, show_default=True,
              help="Scene seconds to run, untimed, before the timed blocks (the dam break "
                   "starts at rest: with 0 the blocks time a fluid that has barely moved, "
                   "which rebuilds its neighbour lists less often than a flowing one).")
@click.option("--repeat", type=click.IntRange(1, None), default=5, show_default=True,
              help="Timed blocks per count (all from the same state); the median is reported.")
@click.option("--threads", "threads_text", metavar="K[,K...]",
              help="Numba threads (default: all cores; with --accuracy 1); a comma list sweeps "
                   "them.")
@click.option("--precision", type=click.Choice(["float32", "float64"]),
              help="Solver precision (default: the scene's scene.precision).")
@click.option("--csv", "csv_path", metavar="FILE", help="Write the rows as CSV ('-': stdout).")
@click.option("--json", "json_path", metavar="FILE",
              help="Write machine, fit and rows as JSON ('-': stdout).")
@click.option("--plot", "plot_path", metavar="FILE.png",
              help="Plot steps/s and the stacked phases against N (with --accuracy: error "
                   "against wall time, Pareto front marked).")
@click.option("--phases/--no-phases", default=True, show_default=True,
              help="Also run the paper's seven separate phases for the breakdown.")
@click.option("--overhead/--no-overhead", default=True, show_default=True,
              help="Also time the step without its phase clocks (A/B).")
@click.option("--output-frames", type=click.IntRange(0, None), default=3, show_default=True,
              help="Frames written to a temporary file to time the writer (0: skip).")
@click.option("--accuracy", is_flag=True,
              help="Sweep the speed/accuracy knobs on the reference problems instead.")
@click.option("--quick", is_flag=True, help="With --accuracy: short runs and few points (tests).")
@click.option("--problems", default=",".join(PROBLEMS), show_default=True,
              help="With --accuracy: reference problems (tank2d, tank3d, martin_moyce_2d, "
                   "martin_moyce_3d).")
@click.option("--duration", type=click.FloatRange(0, None, min_open=True),
              help="With --accuracy: scene seconds per run (default: each scene's own; "
                   "--quick: 0.1 s in 2D, 0.05 s in 3D).")
@click.option("--workers", type=click.IntRange(1, None),
              help="With --accuracy: run the points on a local Dask cluster of this many "
                   "workers, each with --threads Numba threads (default: one after another here).")
@click.option("--scheduler", metavar="tcp://HOST:8786",
              help="With --accuracy: run the points on this Dask scheduler's workers.")
@click.option("--quiet", "-q", is_flag=True, help="No progress lines.")
def bench_command(counts, scene, overrides, steps, min_time, start_time, repeat, threads_text,
                  precision,
                  csv_path, json_path, plot_path, phases, overhead, output_frames, accuracy, quick,
                  problems, duration, workers, scheduler, quiet):
    """Time the solver against particle count (the paper's Section 4.3 and Figures 3-4).

    Each count resizes the scene (spacing and h fixed; the domain and blocks
    scale, so the shape stays) to about that many particles and reports the
    exact count, the first step (JIT compilation) apart, median ms/step with
    its spread, steps/s, particle-steps/s, neighbour pairs/s, per-phase times
    in ms and in the paper's ticks, the writer's time, memory per particle,
    and the growth exponent p of ms/step ~ N^p. Columns: docs/benchmarks.md.

    \b
    sphsim bench --particles 500..10000
    sphsim bench --particles 1e3..1e6*10 --threads 1,2 --csv out.csv --plot speed.png
    sphsim bench --accuracy --plot pareto.png
    """
    from ..console import fail
    from ..errors import InputError, SphsimError
    from ..scene.loader import load_scene

    for p, what in ((csv_path, "--csv"), (json_path, "--json"), (plot_path, "--plot")):
        _check_out(p, what)
    if plot_path:
        from ..console import require

        try:
            require("matplotlib", "plot", "--plot")  # (before the sweep, not after its minutes)
        except SphsimError as e:
            fail(e)
    if csv_path == "-" and json_path == "-":
        raise click.BadParameter("only one of --csv and --json can go to stdout", param_hint="--csv")
    to_err = "-" in (csv_path, json_path)
    log = (lambda s: None) if quiet else (lambda s: click.echo(s, err=True))
    threads = parse_threads(threads_text)
    import numba

    try:
        if accuracy:
            _accuracy_command(problems, quick, duration, threads, csv_path, json_path, plot_path,
                              to_err, log, workers, scheduler)
            return
        base = load_scene(scene, list(overrides) + ([f"scene.precision={precision!r}".replace("'", '"')]
                                                     if precision else []))
        if base["solver.scheme"] != "wcsph":
            # (its tables are WCSPH's phases: another scheme's would print wrong breakdowns)
            raise InputError(f"{base.source}: sphsim bench times the WCSPH scheme's phases; "
                             f"solver.scheme = '{base['solver.scheme']}' has no breakdown here "
                             "yet. Time it with `sphsim run` (its summary gives ms/step) or "
                             "benchmarks/compare_codes.py --scene cube")
        jit = warm_up(base, min(200, counts[0]), phases)
        log(f"bench: JIT: first step {jit['production_s']:.2f} s (production passes)"
            + (f", {jit['phased_s']:.2f} s (phased passes)" if phases else "")
            + f" on a {jit['particles']}-particle copy ({jit['how']})")
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
        others = busy_cores()
        rows = []
        for t in threads:
            if t is not None:
                numba.set_num_threads(t)
            t_eff = int(numba.get_num_threads())
            for req in counts:
                sc, exact = resize_scene(base, req)
                log(f"bench: {exact:,} particles (asked {req:,}), {t_eff} thread(s) ...")
                row = bench_point(sc, req, steps=steps, repeat=repeat, min_time=min_time,
                                  output_frames=output_frames, overhead=overhead, phased=phases,
                                  start_time=start_time, log=log)
                row["threads"] = t_eff
                row["jit_compile_s"] = jit["production_s"]
                rows.append(row)
                if not row.get("unstable"):
                    log(f"       {row['ms_per_step']:.3f} ms/step ({row['ms_min']:.3g}.."
                        f"{row['ms_max']:.3g}), {row['steps_per_s']:.1f} steps/s, first step "
                        f"{row['first_step_s']:.2f} s")
    except SphsimError as e:
        fail(e)
    machine = machine_info()
    fit = _fits(rows)
    title = (f"sphsim bench: {base.source} ({base['scene.name'] or 'unnamed'}, {base.dim}D, "
             f"{base['scene.precision']}); {machine['cpu']}, numba {machine['numba_version']}")
    machine["load_before"] = load
    machine["busy_before"] = others
    out = [speed_table(rows), "", fused_table(rows)]
    if phases:
        out += ["", phase_table(rows)]
        pt = paper_table(rows)
        if pt:
            out += ["", pt]
    out += ["", fit_text(fit), machine_text(machine),
            f"JIT: the first step took {jit['production_s']:.2f} s (production passes)"
            + (f" and {jit['phased_s']:.2f} s (phased passes)" if phases else "")
            + f", {jit['how']}, before the timings"]
    busy = [t for t in {r["threads"] for r in rows}
            if t > 1 and others + t > machine["cores_usable"] + 0.5]
    if busy:
        out.append(f"warning: other processes kept {others:.1f} of {machine['cores_usable']} cores "
                   f"busy just before the timings: with {max(busy)} threads each parallel pass "
                   "waits for a thread the OS has given to another process, so these timings are "
                   "inflated; use --threads 1 or a quiet machine")
    _emit("\n".join(out), to_err)
    cols = columns()
    if csv_path:
        write_csv(rows, csv_path, cols)
    if json_path:
        write_json(dict(kind="speed", command=" ".join(["sphsim"] + sys.argv[1:]), scene=base.source,
                        machine=machine, jit=jit, fit=fit, columns=cols,
                        rows=[{k: r.get(k) for k in cols} for r in rows]), json_path)
    if plot_path:
        plot_speed(rows, plot_path, fit, title)
        log(f"bench: plot -> {plot_path}")


def _accuracy_command(problems_text, quick, duration, threads, csv_path, json_path, plot_path,
                      to_err, log, workers=None, scheduler=None):
    import numba


    problems = [p.strip() for p in problems_text.split(",") if p.strip()]
    bad = [p for p in problems if p not in REFERENCES]
    if bad or not problems:
        raise click.BadParameter(f"{','.join(bad) or problems_text!r}: choose from "
                                 f"{', '.join(REFERENCES)}", param_hint="--problems")
    if len(threads) > 1:
        raise click.BadParameter("--accuracy takes one thread count", param_hint="--threads")
    # one thread unless asked: on a shared machine a parallel pass waits for a thread the OS
    # gave to another process, which would swamp the wall times compared here
    numba.set_num_threads(threads[0] if threads[0] is not None else 1)
    knobs = QUICK_KNOBS if quick else ACCURACY_KNOBS
    durations = None
    if duration is not None:
        durations = {p: duration for p in problems}
    elif quick:
        durations = {p: QUICK_DURATION[p] for p in problems}
    from ..sweep import engine

    if workers and scheduler:
        raise click.BadParameter("give --workers or --scheduler, not both", param_hint="--workers")
    cluster = (engine.local_cluster(*engine.plan(10**6, workers, threads[0] or 1)) if workers else
               engine.connect(scheduler, threads=threads[0] or 1) if scheduler else None)
    log(f"bench --accuracy: {', '.join(problems)}; {'quick' if quick else 'full'} sweep, "
        + (cluster.description if cluster else f"{numba.get_num_threads()} thread(s)"))
    try:
        rows = run_accuracy(problems, knobs, durations, log=log, cluster=cluster)
    finally:
        if cluster is not None:
            cluster.close()
    machine = machine_info()
    text = [accuracy_table(rows, problems), "", "mass / energy / momentum bookkeeping "
            "(mass_error: particles lost or made; energy_growth: max (E(t) - E(0)) / E_pot(0); "
            "momentum_drift: max |P(t) - P(0)| / (M sqrt(2 g H)))",
            bookkeeping_table(rows, problems), "", defaults_verdict(rows, problems), "",
            machine_text(machine)]
    _emit("\n".join(text), to_err)
    cols = accuracy_columns(problems)
    if csv_path:
        write_csv(rows, csv_path, cols)
    if json_path:
        write_json(dict(kind="accuracy", command=" ".join(["sphsim"] + sys.argv[1:]),
                        problems=problems, durations=durations, machine=machine, columns=cols,
                        rows=[{k: r.get(k) for k in cols} for r in rows]), json_path)
    if plot_path:
        plot_accuracy(rows, problems, plot_path,
                      f"sphsim bench --accuracy{' --quick' if quick else ''}: {machine['cpu']}")
        log(f"bench: plot -> {plot_path}")
