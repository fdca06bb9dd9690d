"""Synthetic sphsim output files, written with h5py exactly per docs/output-format.md.

Used by the reader, render and export tests so they do not need the solver.
"""

from __future__ import annotations

import json

import h5py
import numpy as np


def lattice(lo, hi, spacing):
    """Particle centres on a grid of the given spacing filling the box [lo, hi]."""
    axes = [np.arange(a + spacing / 2, b, spacing) for a, b in zip(lo, hi)]
    grid = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grid], axis=1)


def write_run(path, frames, *, dim, spacing, times=None, domain=None, obstacles=(),
              state="complete", failed_frame=-1, precision="float32",
              fields=("position", "velocity", "density", "pressure", "id"),
              gravity=None, rest_density=1000.0, libver=("v110", "v114")):
    """Write a sphsim file.

    frames: list of dicts with "position" (n, dim) and optionally "velocity",
    "density", "pressure", "id" (made up when missing).
    """
    dtype = np.dtype(precision)
    n_frames = len(frames)
    times = np.arange(n_frames) * 0.05 if times is None else np.asarray(times, float)
    lo, hi = domain if domain is not None else (np.zeros(dim), np.ones(dim))
    h = 2.0 * spacing
    params = {"particles.spacing": spacing, "output.fields": list(fields)}
    if gravity is not None:
        params["gravity.g"] = list(gravity)
    with h5py.File(path, "w", libver=libver) as f:  # (the format sphsim writes)
        a = f.attrs
        a["format"] = "sphsim"
        a["format_version"] = 1
        a["dim"] = dim
        for name in ("sphsim_version", "numba_version", "numpy_version",
                     "h5py_version", "python_version"):
            a[name] = "0.0-test"
        a["cpu"] = "synthetic"
        a["threads"] = 1
        a["precision"] = precision
        a["sim_precision"] = precision
        a["particle_radius"] = spacing / 2
        a["spacing"] = spacing
        a["smoothing_length"] = h
        a["mass"] = rest_density * spacing ** dim
        a["rest_density"] = rest_density
        a["created"] = "2024-01-01T00:00:00Z"
        f["scene"] = "# synthetic test scene\n"
        f["parameters"] = json.dumps(params)
        status = {"state": state, "message": f"synthetic {state}",
                  "step": 10 * n_frames, "time": float(times[-1]) if n_frames else 0.0,
                  "failed_frame": failed_frame}
        f.create_dataset("status", data=np.bytes_(json.dumps(status).encode().ljust(1024, b"\0")),
                         dtype="S1024")
        f["domain/lo"] = np.asarray(lo, np.float64)
        f["domain/hi"] = np.asarray(hi, np.float64)
        f["obstacles"] = np.asarray(obstacles, np.float64).reshape(-1, 2, dim)

        counts = np.array([len(fr["position"]) for fr in frames], np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        f["frames/time"] = times
        f["frames/step"] = np.arange(n_frames, dtype=np.int64) * 10
        f["frames/wall"] = np.arange(n_frames, dtype=np.float64) * 0.1
        f["frames/offset"] = offsets
        f["frames/count"] = counts

        def stacked(name, default):
            parts = [np.asarray(fr[name]) if name in fr else default(fr) for fr in frames]
            return np.concatenate(parts) if parts else default({"position": np.zeros((0, dim))})

        columns = {
            "position": lambda fr: np.zeros((0, dim)),
            "velocity": lambda fr: np.zeros_like(fr["position"]),
            "density": lambda fr: np.full(len(fr["position"]), rest_density),
            "pressure": lambda fr: np.zeros(len(fr["position"])),
            "id": lambda fr: np.arange(len(fr["position"])),
        }
        for name in fields:
            data = stacked(name, columns[name])
            store = np.int64 if name == "id" else dtype
            f.create_dataset(f"particles/{name}", data=data.astype(store),
                             maxshape=(None,) + data.shape[1:], chunks=True)
    return path


def resting_block_3d(path, spacing=0.05, n_frames=3, **kw):
    """A block filling the left half (x < 0.5) of a 1 x 0.6 x 0.5 m box, up to y = 0.3.

    Gravity along -y. Speed grows with height so the colour varies.
    """
    lo, hi = np.zeros(3), np.array([1.0, 0.6, 0.5])
    pos = lattice([0, 0, 0], [0.5, 0.3, 0.5], spacing)
    vel = np.zeros_like(pos)
    vel[:, 0] = pos[:, 1]
    frames = [{"position": pos, "velocity": vel * (1 + k)} for k in range(n_frames)]
    obstacles = [[[0.7, 0.0, 0.2], [0.8, 0.1, 0.3]]]
    return write_run(path, frames, dim=3, spacing=spacing, domain=(lo, hi),
                     obstacles=obstacles, gravity=(0, -9.81, 0), **kw)


def block_2d(path, spacing=0.02, n_frames=3, **kw):
    """A 2D block filling the left half (x < 0.5) of a 1 x 0.6 m box up to y = 0.4."""
    lo, hi = np.zeros(2), np.array([1.0, 0.6])
    pos = lattice([0, 0], [0.5, 0.4], spacing)
    vel = np.stack([pos[:, 1], np.zeros(len(pos))], axis=1)
    frames = [{"position": pos, "velocity": vel * (1 + k)} for k in range(n_frames)]
    obstacles = [[[0.7, 0.0], [0.8, 0.1]]]
    return write_run(path, frames, dim=2, spacing=spacing, domain=(lo, hi),
                     obstacles=obstacles, gravity=(0, -9.81), **kw)


def emitter_run(path, spacing=0.05, n_frames=4, **kw):
    """3D run whose particle count grows every frame (an emitter), from 0 particles."""
    lo, hi = np.zeros(3), np.ones(3)
    full = lattice([0, 0, 0], [0.5, 0.5, 0.5], spacing)
    sizes = np.linspace(0, len(full), n_frames).astype(int)
    frames = [{"position": full[:m], "velocity": np.ones((m, 3)) * 0.1 * (k + 1),
               "id": np.arange(m)} for k, m in enumerate(sizes)]
    return write_run(path, frames, dim=3, spacing=spacing, domain=(lo, hi), **kw)


def unstable_run(path, n_frames=3, **kw):
    """A 2D block whose status says the run went unstable at its last frame."""
    return block_2d(path, n_frames=n_frames, state="unstable",
                    failed_frame=n_frames - 1, **kw)


def column_3d(path, spacing=0.01, n_frames=20, seed=0, **kw):
    """A 0.40 x 0.63 x 0.40 m water column in a 1.6 x 0.8 x 0.4 m tank, moving along x:
    100,800 particles at the default 1 cm spacing (the render timing in docs/render.md)."""
    pos = lattice([0, 0, 0], [0.40, 0.63, 0.40], spacing)
    rng = np.random.default_rng(seed)
    frames = [{"position": pos + rng.normal(0, spacing / 10, pos.shape) + [0.02 * k, 0, 0],
               "velocity": rng.normal(0, 1, pos.shape)} for k in range(n_frames)]
    return write_run(path, frames, dim=3, spacing=spacing, domain=([0, 0, 0], [1.6, 0.8, 0.4]),
                     gravity=(0, -9.81, 0), **kw)
