"""A run's metrics, read back from its file: the accuracy metrics of `sphsim bench
--accuracy` (accuracy.metrics) where the study's scene is a reference problem, and the study's
probes.

accuracy.metrics samples a live run every step; a study's run is its file (it may have been
resumed on another worker, so nothing sampled in memory survives), so here the same metric
functions are applied to the stored frames: the tank's pressures are averaged over the
frames of the last accuracy.metrics.PRESSURE_WINDOW of the run instead of every step, and the
Martin & Moyce front and height are interpolated linearly between frames to the tables'
times instead of taken at the first step after each. With the shipped scenes' frame
intervals the two differ by a fraction of the errors they measure; the keys are the same.
The conservation metrics (energy_growth, ...) take the frames as their samples.
"""

from __future__ import annotations

import math

import numpy as np

from ..accuracy import metrics as M


class _Frame:
    """A stored frame as the metric helpers read a Simulation: .time, .field(name)."""

    def __init__(self, run, k: int, fields):
        self.time = float(run.times[k])
        self._data = run.frame(k, fields)

    def field(self, name):
        return self._data[name]


def file_metrics(run, spec: dict) -> dict:
    """Metrics of a complete run (reader.Run) for its table row: the reference problem's
    (spec["metrics"]: tank, martin_moyce or none) and "probe.NAME" per probe."""
    out: dict = {}
    kind = spec.get("metrics", "none")
    if kind != "none" or spec.get("probes"):
        from ..scene.loader import parse_scene

        sc = parse_scene(spec["text"], spec["source"], spec["overrides"])
        if kind == "tank":
            out.update(tank(run, sc))
        elif kind == "martin_moyce":
            out.update(martin_moyce(run, sc))
        for p in spec.get("probes", []):
            out[f"probe.{p['name']}"] = probe(run, sc, p)
    return out


def _needs(run, fields) -> bool:
    return all(f in run.fields for f in fields)


def _conservation(run, sc, H: float, ke_final: bool = False) -> dict:
    """accuracy.metrics.Recorder.conservation over the stored frames (and ke_final, the
    kinetic energy of the last frame / the initial potential energy, as the tank's)."""
    if not _needs(run, ("velocity", "density")):
        return {}
    sim0 = _Frame(run, 0, ("position",))
    sim0.scene = sc
    rec = M.Recorder(sim0, every=0.0)
    for k in range(run.n_frames):
        rec.sample(_Frame(run, k, ("position", "velocity", "density")))
    pos0 = np.asarray(sim0.field("position"), float)
    g = float(np.linalg.norm(sc["gravity.g"]))
    e_ref = M.energy(pos0, np.zeros_like(pos0), None, sc["fluid.mass"], sc["gravity.g"],
                     sc["domain.lo"])["potential"]
    mtot = sc["fluid.mass"] * int(run.counts[0])
    out = rec.conservation(e_ref, mtot * math.sqrt(2 * g * H))
    if ke_final:
        out["ke_final"] = rec.KE[-1] / e_ref
    return out


def tank(run, sc) -> dict:
    """accuracy.metrics.tank_metrics' keys from the frames (pressure_samples: the frames
    averaged)."""
    if not _needs(run, ("pressure", "density", "id")):
        return {}
    ax = M.up_axis(sc["gravity.g"])
    g = float(np.linalg.norm(sc["gravity.g"]))
    floor = float(sc["domain.lo"][ax])
    b = sc.blocks[0]
    H = b["hi"][ax] - b["lo"][ax]
    top = b["hi"][ax] - floor
    s, h, rho0 = sc["fluid.spacing"], sc["fluid.h"], sc["fluid.rest_density"]
    first = _Frame(run, 0, ("position", "id"))
    last = _Frame(run, run.n_frames - 1, ("position", "density", "pressure", "id"))
    mean = M.TimeMean(("pressure",), start=(1 - M.PRESSURE_WINDOW) * sc["time.duration"])
    for k in range(run.n_frames):
        if run.times[k] >= mean.start:
            mean(_Frame(run, k, ("pressure", "id")))
    pos = np.asarray(last.field("position"), float)
    p = mean.values("pressure", last.field("id")) if mean.samples else last.field("pressure")
    out = M.hydrostatic_pressure_error(pos, p, rho0, g, top, H, ax, floor)
    out["pressure_samples"] = float(mean.samples)
    out.update(M.density_error(last.field("density"), pos, rho0, top, h, ax, floor))
    per = [(sc["domain.hi"][a] - sc["domain.lo"][a]) if sc["domain.periodic"][a] else 0.0
           for a in range(sc.dim)]
    pos0 = np.asarray(first.field("position"), float)
    out.update(M.drift(pos0, first.field("id"), pos, last.field("id"), s, per))
    out["surface_drop"] = (M.surface_height(pos0, s, ax, b["lo"], b["hi"], floor)
                           - M.surface_height(pos, s, ax, b["lo"], b["hi"], floor)) / H
    out.update(M.mass_error(int(run.counts[-1]), sc["fluid.mass"], int(run.counts[0]),
                            rho0 * M.block_volume(sc)))
    out.update(_conservation(run, sc, H, ke_final=True))
    return out


def martin_moyce(run, sc) -> dict:
    """accuracy.metrics.mm_metrics' keys from the frames."""
    ax = M.up_axis(sc["gravity.g"])
    g = float(np.linalg.norm(sc["gravity.g"]))
    floor = float(sc["domain.lo"][ax])
    b = sc.blocks[0]
    a = b["hi"][0] - b["lo"][0]
    H0 = b["hi"][ax] - b["lo"][ax]
    back = float(sc["domain.lo"][0])
    s = sc["fluid.spacing"]
    Z, Hh = np.empty(run.n_frames), np.empty(run.n_frames)
    for k in range(run.n_frames):
        pos = run.frame(k)["position"]
        Z[k] = M.front_position(pos, s, floor, back) / a
        Hh[k] = M.residual_height(pos, s, a, floor, back) / H0
    tf, th = M.mm_times(a, g)
    t = run.times

    def at(times, y):  # linear between frames; nan past the last one
        return np.where(times <= t[-1] * (1 + 1e-12), np.interp(times, t, y), np.nan)

    out = M.table_errors(at(tf, Z), M.MM_FRONT[:, 1], "front")
    out.update(M.table_errors(at(th, Hh), M.MM_HEIGHT[:, 1], "height"))
    out["front_Z_end"], out["height_H_end"] = float(Z[-1]), float(Hh[-1])
    out.update(M.mass_error(int(run.counts[-1]), sc["fluid.mass"], int(run.counts[0]),
                            sc["fluid.rest_density"] * M.block_volume(sc)))
    out.update(_conservation(run, sc, H0))
    return out


def probe(run, sc, p: dict) -> float:
    """A probe's value: the Shepard-normalised Wendland average of its field over the
    particles within h of its point, at the frame nearest its time (the last frame when it
    has none); nan where no particle is that close or the file lacks the field. Units:
    pressure Pa, density kg/m^dim, speed and velocity_* m/s."""
    k = run.n_frames - 1 if p.get("time") is None else run.nearest_frame(p["time"])
    name = p["field"]
    need = "velocity" if name.startswith("velocity") or name == "speed" else name
    if need not in run.fields:
        return math.nan
    d = run.frame(k, ("position", need))
    pos = np.asarray(d["position"], float)
    r = np.sqrt(((pos - np.asarray(p["at"], float)) ** 2).sum(1)) / sc["fluid.h"]
    near = r < 1.0
    if not near.any():
        return math.nan
    q = r[near]
    w = (1 - q) ** 4 * (1 + 4 * q)  # Wendland C2 without its constant (it cancels)
    v = np.asarray(d[need], float)[near]
    if name == "speed":
        v = np.sqrt((v ** 2).sum(1))
    elif name.startswith("velocity_"):
        v = v[:, "xyz".index(name[-1])]
    return float((w * v).sum() / w.sum())
