"""Accuracy metrics for validation, benchmarks and tests.

Every metric is a plain function of arrays (positions (n, dim), velocities
(n, dim), densities (n,), pressures (n,), ids (n,)) and a few scalars, so it
works the same on a live `Simulation` (`sim.field(...)`) and on frames read
back from an output file. Each returns numbers a test can hold against a
tolerance. Units are SI; "dim" is the scene dimension (in 2D a "volume" is an
area and a density is kg/m^2). The vertical axis is the one gravity points
along (y in every shipped scene); heights are measured from the domain floor.

The runners at the end (`run_reference`) run one of the shipped validation
scenes without writing a file, sample what they need while it runs, and return
one flat dict of floats (the benchmark, `sphsim bench --accuracy`, and the
validation tests use them). Definitions, tolerances and measured values:
docs/validation.md.

Reference data (Martin & Moyce 1952, Phil. Trans. R. Soc. A 244:312-324,
Tables 2 and 6, 2D column of width a = 2.25 in, height 2a) are embedded below
as MM_FRONT and MM_HEIGHT; they are the numbers of
shared/reference/validation/martin_moyce_1952_{front,height}.csv (a test
checks the two agree).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..physics.energy import energy, eos_of, internal_energy  # noqa: F401 (the metrics' API)

# ---------------------------------------------------------------------------
# reference data

#: Martin & Moyce (1952) Table 2: surge front. T = t sqrt(2 g / a) (n^2 = 2),
#: Z = z / a with z the front's distance from the back wall (Z = 1 at T = 0).
MM_FRONT = np.array([
    (0.41, 1.11), (0.84, 1.22), (1.19, 1.44), (1.43, 1.67), (1.63, 1.89), (1.83, 2.11),
    (1.98, 2.33), (2.20, 2.56), (2.32, 2.78), (2.51, 3.00), (2.65, 3.22), (2.83, 3.44),
    (2.98, 3.67), (3.11, 3.89), (3.33, 4.11)])

#: Martin & Moyce (1952) Table 6: residual column height at the back wall.
#: tau = t sqrt(g / a) (no factor n), H = height / (2 a) (H = 1 at tau = 0).
MM_HEIGHT = np.array([
    (0.56, 0.94), (0.77, 0.89), (0.93, 0.83), (1.08, 0.78), (1.28, 0.72), (1.46, 0.67),
    (1.66, 0.61), (1.84, 0.56), (2.00, 0.50), (2.21, 0.44), (2.45, 0.39), (2.70, 0.33),
    (3.06, 0.28), (3.44, 0.22), (4.20, 0.17), (5.25, 0.11), (7.40, 0.06)])

REFERENCES = ("tank2d", "tank3d", "martin_moyce_2d", "martin_moyce_3d")
# the errors that rank a point of the speed/accuracy trade, per problem (their mean)
PRIMARY = {"tank2d": ["p_rms"], "tank3d": ["p_rms"],
           "martin_moyce_2d": ["front_rel_rms", "height_rel_rms"],
           "martin_moyce_3d": ["front_rel_rms", "height_rel_rms"]}

#: Quantile used to locate the surge front and the residual height: the
#: 99th percentile, so a few splashed particles do not move either.
FRONT_QUANTILE = 0.99
#: Particles counted for the front: those within this many spacings of the floor.
FRONT_LAYER_SPACINGS = 3.0
#: Particles counted for the residual height: those within this fraction of the
#: column width a of the back wall (but at least HEIGHT_BAND_SPACINGS spacings).
HEIGHT_BAND_FRACTION = 0.1
HEIGHT_BAND_SPACINGS = 2.0


def configs_dir() -> Path:
    """The shipped scenes: the package's own scene files (sphsim/scenes/, installed with
    it; configs/ in the source tree holds the same files), so `sphsim bench --accuracy`
    works from a pip install."""
    from ..scene.loader import builtin_scenes_dir

    return builtin_scenes_dir()


# ---------------------------------------------------------------------------
# geometry helpers


def up_axis(g) -> int:
    """Index of the axis gravity is (most nearly) aligned with; 1 (y) without gravity."""
    g = np.asarray(g, float)
    if not np.any(g):
        return 1
    return int(np.argmax(np.abs(g)))


def surface_height(pos: np.ndarray, spacing: float, axis: int = 1, lo=None, hi=None,
                   floor: float = 0.0) -> float:
    """Free-surface height [m] above `floor` of a resting body of fluid.

    The mean over columns of the highest particle centre in each column, plus
    spacing / 2 (a particle fills half a spacing above its centre, so a fresh
    block of height H gives exactly H). Columns are bins of width 2 spacings
    along each horizontal axis between lo and hi (the fluid's horizontal
    extent; default the particles' extent); empty bins are skipped.
    """
    pos = np.asarray(pos, float)
    if pos.shape[0] == 0:
        return float("nan")
    horiz = [a for a in range(pos.shape[1]) if a != axis]
    lo = pos[:, horiz].min(0) if lo is None else np.asarray(lo, float)[horiz]
    hi = pos[:, horiz].max(0) + 1e-12 if hi is None else np.asarray(hi, float)[horiz]
    w = 2.0 * spacing
    nb = np.maximum(1, np.floor((hi - lo) / w).astype(int))
    idx = np.clip(((pos[:, horiz] - lo) / w).astype(int), 0, nb - 1)
    flat = np.ravel_multi_index(tuple(idx.T), tuple(nb))
    top = np.full(int(np.prod(nb)), -np.inf)
    np.maximum.at(top, flat, pos[:, axis])
    top = top[np.isfinite(top)]
    return float(top.mean() + 0.5 * spacing - floor)


# ---------------------------------------------------------------------------
# hydrostatic tank


def hydrostatic_pressure_error(pos, p, rho0: float, g: float, surface: float, height: float,
                               axis: int = 1, floor: float = 0.0, bands: int = 4) -> dict:
    """Pressure against the hydrostatic p_ref = rho0 g (surface - z).

    pos (n, dim) [m], p (n,) [Pa], rho0 [kg/m^dim], g = |g| [m/s^2], surface:
    free-surface height [m] above floor (the initial block top), height: fluid
    depth H [m] used to scale (rho0 g H is the bottom pressure). Errors are
    (p - p_ref) / (rho0 g H), dimensionless:

    - p_rms, p_max: RMS and largest |error| over all particles;
    - p_band{k}_mean, p_band{k}_rms (k = 0..bands-1): signed mean and RMS of the
      error among particles at depth (surface - z) / H in [k/bands, (k+1)/bands)
      (band 0 is the top; the deepest band also takes depth >= 1);
    - p_bottom: the mean error of the deepest band (the weight of the column).
    """
    pos, p = np.asarray(pos, float), np.asarray(p, float)
    z = pos[:, axis] - floor
    depth = surface - z
    scale = rho0 * g * height
    err = (p - rho0 * g * depth) / scale
    out = dict(p_rms=float(np.sqrt(np.mean(err**2))), p_max=float(np.abs(err).max()))
    band = np.clip(np.floor(depth / height * bands).astype(int), 0, bands - 1)
    for k in range(bands):
        e = err[band == k]
        out[f"p_band{k}_mean"] = float(e.mean()) if e.size else float("nan")
        out[f"p_band{k}_rms"] = float(np.sqrt(np.mean(e**2))) if e.size else float("nan")
    out["p_bottom"] = out[f"p_band{bands - 1}_mean"]
    return out


def density_error(rho, pos, rho0: float, surface: float, h: float, axis: int = 1,
                  floor: float = 0.0) -> dict:
    """Density deviation from rest, dimensionless.

    rho_max_err: max |rho / rho0 - 1| over interior particles, those deeper
    than h (the kernel support) below the free surface at height `surface`
    (near the surface the kernel sum is cut off: SPH's free-surface
    deficiency, reported apart as rho_surface_min, the smallest rho / rho0
    among the others). rho_mean_err: mean (rho / rho0 - 1) of the interior.
    """
    rho, pos = np.asarray(rho, float), np.asarray(pos, float)
    inner = (pos[:, axis] - floor) < surface - h
    r = rho / rho0 - 1
    ri = r[inner] if inner.any() else r
    rs = r[~inner]
    return dict(rho_max_err=float(np.abs(ri).max()), rho_mean_err=float(ri.mean()),
                rho_surface_min=float(1 + rs.min()) if rs.size else float("nan"))


def drift(pos0, ids0, pos, ids, spacing: float, periodic_lengths=None) -> dict:
    """Displacement of particles from their start, matched by id, in spacings.

    drift_rms: sqrt(mean |x - x0|^2) / spacing; drift_max: max |x - x0| /
    spacing. periodic_lengths (dim,) with 0 for non-periodic axes takes the
    shortest image across periodic axes. Particles missing from either set are
    ignored.
    """
    d = displacement(pos0, ids0, pos, ids, periodic_lengths)
    if d.size == 0:
        return dict(drift_rms=float("nan"), drift_max=float("nan"))
    r = np.sqrt((d**2).sum(1)) / spacing
    return dict(drift_rms=float(np.sqrt(np.mean(r**2))), drift_max=float(r.max()))


def displacement(pos0, ids0, pos, ids, periodic_lengths=None) -> np.ndarray:
    """x - x0 (k, dim) for the particles present in both, matched by id."""
    pos0, pos = np.asarray(pos0, float), np.asarray(pos, float)
    ids0, ids = np.asarray(ids0), np.asarray(ids)
    common, i0, i1 = np.intersect1d(ids0, ids, assume_unique=True, return_indices=True)
    d = pos[i1] - pos0[i0]
    if periodic_lengths is not None:
        L = np.asarray(periodic_lengths, float)
        per = L > 0
        d[:, per] -= L[per] * np.round(d[:, per] / L[per])
    return d


# ---------------------------------------------------------------------------
# Martin & Moyce column collapse


def front_position(pos, spacing: float, floor: float = 0.0, back: float = 0.0,
                   quantile: float = FRONT_QUANTILE, layer: float = FRONT_LAYER_SPACINGS) -> float:
    """Surge-front distance from the back wall [m].

    Among particles whose centre is within `layer` spacings of the floor (the
    horizontal axis is x, vertical y), the `quantile` of x (the smallest x with
    at least that fraction of them at or behind it), plus spacing / 2 (the
    fluid's edge lies half a spacing beyond the last centre; at release this
    gives exactly the column width, as long as fewer than 1 / (1 - quantile)
    particles are counted). Minus the back wall's x.
    """
    pos = np.asarray(pos, float)
    near = pos[:, 1] - floor < layer * spacing
    if not near.any():
        return float("nan")
    return float(np.quantile(pos[near, 0], quantile, method="higher") + 0.5 * spacing - back)


def residual_height(pos, spacing: float, width: float, floor: float = 0.0, back: float = 0.0,
                    quantile: float = FRONT_QUANTILE) -> float:
    """Residual column height at the back wall [m].

    Among particles within max(HEIGHT_BAND_FRACTION * width,
    HEIGHT_BAND_SPACINGS * spacing) of the back wall (x), the `quantile` of y
    (as in front_position), plus spacing / 2, minus the floor. width: the
    column width a [m].
    """
    pos = np.asarray(pos, float)
    band = max(HEIGHT_BAND_FRACTION * width, HEIGHT_BAND_SPACINGS * spacing)
    near = pos[:, 0] - back < band
    if not near.any():
        return 0.0
    return float(np.quantile(pos[near, 1], quantile, method="higher") + 0.5 * spacing - floor)


def mm_times(a: float, g: float = 9.81) -> tuple[np.ndarray, np.ndarray]:
    """Scene times [s] (t = 0 at release) of the front and height table rows."""
    return MM_FRONT[:, 0] / math.sqrt(2 * g / a), MM_HEIGHT[:, 0] / math.sqrt(g / a)


def table_errors(sim_values, ref_values, prefix: str) -> dict:
    """{prefix}_rms, {prefix}_max (absolute, in the table's units) and
    {prefix}_rel_rms (RMS of (sim - ref) / ref) of sim against the table;
    nan entries (times not reached) are left out, and {prefix}_points says how
    many rows were compared."""
    s, r = np.asarray(sim_values, float), np.asarray(ref_values, float)
    ok = np.isfinite(s)
    if not ok.any():
        return {f"{prefix}_rms": float("nan"), f"{prefix}_max": float("nan"),
                f"{prefix}_rel_rms": float("nan"), f"{prefix}_points": 0.0}
    e = s[ok] - r[ok]
    return {f"{prefix}_rms": float(np.sqrt(np.mean(e**2))), f"{prefix}_max": float(np.abs(e).max()),
            f"{prefix}_bias": float(e.mean()),
            f"{prefix}_rel_rms": float(np.sqrt(np.mean((e / r[ok]) ** 2))),
            f"{prefix}_points": float(ok.sum())}


# ---------------------------------------------------------------------------
# conservation


def momentum(vel, mass: float) -> np.ndarray:
    """Total momentum m sum v (dim,) [kg m/s (per m^(3-dim))]."""
    return mass * np.asarray(vel, float).sum(0)


def mass_error(n: int, mass: float, n0: int, expected: float | None = None) -> dict:
    """mass_error: |n m - n0 m| / (n0 m) (particles are neither lost nor made:
    exactly 0); mass_lattice_error: (n m - expected) / expected, with expected
    the fluid mass the scene describes (rest density x block volume; SPH's
    particle mass is rest density / the lattice kernel sum, within ~1% of
    rest density x spacing^dim). Dimensionless."""
    out = dict(mass_error=abs(n - n0) / max(n0, 1))
    if expected:
        out["mass_lattice_error"] = (n * mass - expected) / expected
    return out


# ---------------------------------------------------------------------------
# sampling a run


class Recorder:
    """A progress callback that samples a run.

    timed_run takes the first sample (the initial state, densities computed).
    Every call (after every step) it records, at most every `every` seconds
    of scene time, the time, energies, momentum and the top speed; at each of
    `snap_times` (the first step at or after it) it calls each of `snap_fns`
    (name -> fn(sim) -> float) and stores the result. The time it spends is
    kept in `self.spent` [s wall] so runners can leave it out of the timing.
    """

    def __init__(self, sim, every: float, snap_times=(), snap_fns=None, eos=True):
        self.sim = sim
        sc = sim.scene
        self.mass = sc["fluid.mass"]
        self.g = np.asarray(sc["gravity.g"], float)
        self.floor = np.asarray(sc["domain.lo"], float)
        self.eos = eos_of(sc) if eos else None
        self.every = every
        self.next = 0.0
        self.snap_times = np.sort(np.asarray(snap_times, float))
        self.snap_fns = snap_fns or {}
        self.snaps = {k: np.full(self.snap_times.size, np.nan) for k in self.snap_fns}
        self.snap_k = 0
        self.t, self.E, self.KE, self.P, self.vmax = [], [], [], [], []
        self.hooks: list = []  # more callbacks, called every step (TimeMean)
        self.spent = 0.0

    def sample(self, sim) -> None:
        v = sim.field("velocity")
        e = energy(sim.field("position"), v, sim.field("density"), self.mass, self.g, self.floor,
                   self.eos)
        self.t.append(sim.time)
        self.E.append(e["total"])
        self.KE.append(e["kinetic"])
        self.P.append(momentum(v, self.mass))
        self.vmax.append(float(np.sqrt((np.asarray(v, float) ** 2).sum(1).max())) if len(v) else 0.0)

    def __call__(self, sim) -> None:
        t0 = time.perf_counter()
        if sim.time >= self.next:
            self.sample(sim)
            self.next = sim.time + self.every
        while self.snap_k < self.snap_times.size and sim.time >= self.snap_times[self.snap_k] * (1 - 1e-12):
            for k, fn in self.snap_fns.items():
                self.snaps[k][self.snap_k] = fn(sim)
            self.snap_k += 1
        for hook in self.hooks:
            hook(sim)
        self.spent += time.perf_counter() - t0

    def conservation(self, e_ref: float, p_ref: float) -> dict:
        """energy_growth: max_t (E(t) - E(0)) / e_ref (E = kinetic + potential +
        elastic; > 0 means energy was created); energy_change: (E(end) - E(0))
        / e_ref; momentum_drift: max_t |P(t) - P(0)| / p_ref; ke_max_growth:
        max_t (KE(t) - KE(0)) / e_ref. Dimensionless."""
        E = np.asarray(self.E)
        KE = np.asarray(self.KE)
        P = np.asarray(self.P)
        return dict(energy_growth=float((E - E[0]).max() / e_ref),
                    energy_change=float((E[-1] - E[0]) / e_ref),
                    ke_max_growth=float((KE - KE[0]).max() / e_ref),
                    momentum_drift=float(np.sqrt(((P - P[0]) ** 2).sum(1)).max() / p_ref))


#: Fraction of a tank run (its end) over which particle pressures are averaged (tank_metrics).
PRESSURE_WINDOW = 0.25


class TimeMean:
    """Per-particle time means of some fields over the steps from scene time `start` on,
    matched by particle id (the solver reorders the particles). A progress callback
    (Recorder.hooks); the particle count must stay fixed."""

    def __init__(self, fields, start: float):
        self.fields, self.start = tuple(fields), start
        self.sums: dict = {f: None for f in self.fields}
        self.samples = 0

    def __call__(self, sim) -> None:
        if sim.time < self.start:
            return
        order = np.argsort(sim.field("id"), kind="stable")
        for f in self.fields:
            v = np.asarray(sim.field(f), float)[order]
            self.sums[f] = v if self.sums[f] is None else self.sums[f] + v
        self.samples += 1

    def values(self, name: str, ids) -> np.ndarray:
        """The mean of `name` for the particles `ids`, in their order."""
        ids = np.asarray(ids)
        return (self.sums[name] / max(self.samples, 1))[np.argsort(np.argsort(ids, kind="stable"))]


def timed_run(sim, recorder=None) -> dict:
    """Run `sim` to its duration. The first step (JIT compilation, frame 0) is
    timed apart as compile_s; wall_s is the rest, without the recorder's own
    time. Returns wall_s, compile_s, steps, particles, unstable (0/1),
    t_end [s] and, when unstable, `message`."""
    from ..errors import UnstableError

    out = dict(unstable=0.0)
    t0 = time.perf_counter()
    if recorder is not None and sim.steps == 0:
        sim.stepper.neighbour_pass()  # densities of the initial state, for E(0)
        recorder.sample(sim)
    try:
        sim.run(progress=recorder, max_steps=1)
        t1 = time.perf_counter()
        spent0 = recorder.spent if recorder else 0.0
        try:
            sim.run(progress=recorder)
        finally:
            t2 = time.perf_counter()
            out["wall_s"] = t2 - t1 - ((recorder.spent - spent0) if recorder else 0.0)
            out["compile_s"] = t1 - t0
    except UnstableError as e:
        out["unstable"] = 1.0
        out["message"] = str(e)
        out.setdefault("compile_s", time.perf_counter() - t0)
        out.setdefault("wall_s", 0.0)
    if recorder is not None:  # the last state
        recorder.sample(sim)
    out.update(steps=float(sim.steps), particles=float(sim.n), t_end=float(sim.time))
    return out


# ---------------------------------------------------------------------------
# runners


def _load(name: str, overrides, duration):
    from ..scene.loader import load_scene

    if name not in REFERENCES:
        raise ValueError(f"unknown reference {name!r}; choose one of {', '.join(REFERENCES)}")
    ov = list(overrides or [])
    if duration is not None:
        ov.append(f"time.duration={float(duration)!r}")
    return load_scene(configs_dir() / f"{name}.toml", ov)


def block_volume(scene) -> float:
    """Sum of the [[block]] volumes [m^dim]."""
    return float(sum(np.prod(np.subtract(b["hi"], b["lo"])) for b in scene.blocks))


def run_reference(name: str, overrides: list[str] = (), duration: float | None = None) -> dict:
    """Run a shipped validation scene (configs/<name>.toml) and measure it.

    name: "tank2d", "tank3d", "martin_moyce_2d" or "martin_moyce_3d";
    overrides: `table.key=value` strings (as `--set`); duration: scene time
    [s] instead of the scene's time.duration. No output file is written.

    Always: wall_s (run wall time after the first step, without the sampling),
    compile_s (the first step, JIT compilation included), steps, particles,
    unstable (0/1), t_end, mass_error, energy_growth, energy_change,
    ke_max_growth, momentum_drift (see Recorder.conservation; e_ref is the
    initial potential energy m g (z - floor) summed, p_ref = total mass x
    sqrt(2 g H)).
    Tanks (tank_metrics): p_rms, p_max, p_band{k}_mean/_rms, p_bottom,
    rho_max_err, rho_mean_err, rho_surface_min, drift_rms, drift_max,
    surface_drop, ke_final.
    Martin & Moyce (mm_metrics): front_rms/_max/_bias/_rel_rms/_points (Z
    units), height_rms/_max/_bias/_rel_rms/_points (H units), front_Z_end.
    """
    sc = _load(name, overrides, duration)
    if name.startswith("tank"):
        return tank_metrics(sc)
    return mm_metrics(sc)


def _setup(sc):
    from ..solver.simulation import Simulation

    sim = Simulation(sc)
    ax = up_axis(sc["gravity.g"])
    g = float(np.linalg.norm(sc["gravity.g"]))
    floor = float(sc["domain.lo"][ax])
    return sim, ax, g, floor


def tank_metrics(sc) -> dict:
    """Run a hydrostatic-tank scene (one block of fluid at rest) and measure
    the final state; see run_reference for the keys. surface_drop is
    (surface(0) - surface(end)) / H with surface() = surface_height (> 0: the
    column sank); ke_final is the kinetic energy at the end / the initial
    potential energy."""
    sim, ax, g, floor = _setup(sc)
    b = sc.blocks[0]
    H = b["hi"][ax] - b["lo"][ax]
    top = b["hi"][ax] - floor
    s, h, rho0 = sc["fluid.spacing"], sc["fluid.h"], sc["fluid.rest_density"]
    pos0 = np.array(sim.field("position"), float)
    ids0 = np.array(sim.field("id"))
    n0 = sim.n
    surf0 = surface_height(pos0, s, ax, b["lo"], b["hi"], floor)
    rec = Recorder(sim, every=sc["time.duration"] / 400)
    e_ref = energy(pos0, np.zeros_like(pos0), None, sc["fluid.mass"], sc["gravity.g"],
                   sc["domain.lo"])["potential"]
    mean = TimeMean(("pressure",), start=(1 - PRESSURE_WINDOW) * sc["time.duration"])
    rec.hooks.append(mean)
    out = timed_run(sim, rec)
    pos = np.asarray(sim.field("position"), float)
    # the pressure averaged over the last PRESSURE_WINDOW of the run, particle by particle:
    # the column rings (acoustic waves of a few mm/s carry pressures of several % of rho g H),
    # and a gauge reads the mean
    p_mean = (mean.values("pressure", sim.field("id")) if mean.samples else
              np.asarray(sim.field("pressure")))
    out.update(hydrostatic_pressure_error(pos, p_mean, rho0, g, top, H, ax, floor))
    out["pressure_samples"] = float(mean.samples)
    out.update(density_error(sim.field("density"), pos, rho0, top, h, ax, floor))
    per = [(sc["domain.hi"][a] - sc["domain.lo"][a]) if sc["domain.periodic"][a] else 0.0
           for a in range(sc.dim)]
    out.update(drift(pos0, ids0, pos, sim.field("id"), s, per))
    out["surface_drop"] = (surf0 - surface_height(pos, s, ax, b["lo"], b["hi"], floor)) / H
    out.update(mass_error(sim.n, sc["fluid.mass"], n0, rho0 * block_volume(sc)))
    mtot = sc["fluid.mass"] * n0
    out.update(rec.conservation(e_ref, mtot * math.sqrt(2 * g * H)))
    out["ke_final"] = rec.KE[-1] / e_ref
    return out


def mm_metrics(sc) -> dict:
    """Run a Martin & Moyce column scene (one block against the low-x wall on
    the floor) and compare front and residual height with the tables at the
    table times, t = 0 at release; see run_reference for the keys. Rows past
    the end of the run (or past an instability) are not compared."""
    sim, ax, g, floor = _setup(sc)
    b = sc.blocks[0]
    a = b["hi"][0] - b["lo"][0]
    H0 = b["hi"][ax] - b["lo"][ax]
    back = float(sc["domain.lo"][0])
    s = sc["fluid.spacing"]
    tf, th = mm_times(a, g)
    times = np.concatenate([tf, th])
    fns = {"front": lambda sm: front_position(sm.field("position"), s, floor, back) / a,
           "height": lambda sm: residual_height(sm.field("position"), s, a, floor, back) / H0}
    n0 = sim.n
    pos0 = np.array(sim.field("position"), float)
    rec = Recorder(sim, every=sc["time.duration"] / 400, snap_times=times, snap_fns=fns)
    e_ref = energy(pos0, np.zeros_like(pos0), None, sc["fluid.mass"], sc["gravity.g"],
                   sc["domain.lo"])["potential"]
    out = timed_run(sim, rec)
    order = np.argsort(times, kind="stable")
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    Z = rec.snaps["front"][inv[:tf.size]]
    Hh = rec.snaps["height"][inv[tf.size:]]
    out.update(table_errors(Z, MM_FRONT[:, 1], "front"))
    out.update(table_errors(Hh, MM_HEIGHT[:, 1], "height"))
    pos = sim.field("position")
    out["front_Z_end"] = front_position(pos, s, floor, back) / a
    out["height_H_end"] = residual_height(pos, s, a, floor, back) / H0
    out.update(mass_error(sim.n, sc["fluid.mass"], n0, sc["fluid.rest_density"] * block_volume(sc)))
    mtot = sc["fluid.mass"] * n0
    out.update(rec.conservation(e_ref, mtot * math.sqrt(2 * g * H0)))
    return out
