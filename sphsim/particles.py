"""Particles from a scene: lattice blocks and emitter nozzles.

Particle centres of a block sit at lo + (i + 1/2) spacing, so a block of
volume V holds V / spacing^dim particles and rest_density * spacing^dim is the
mass that gives the block its rest density.
"""

from __future__ import annotations

import math

import numpy as np

from .scene import Scene


def block_positions(lo, hi, spacing: float, jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    """Lattice points inside the box [lo, hi] (shape (dim, n), float64)."""
    axes = []
    for a0, a1 in zip(lo, hi):
        count = int(math.floor((a1 - a0) / spacing + 1e-9))
        axes.append(a0 + (np.arange(count) + 0.5) * spacing)
    grids = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([g.ravel(order="F") for g in grids])  # x fastest
    if jitter > 0:
        rng = np.random.default_rng(seed)
        pts = pts + rng.uniform(-jitter, jitter, pts.shape) * spacing
        pts = np.clip(pts, np.asarray(lo)[:, None], np.asarray(hi)[:, None])
    return pts


def initial_particles(sc: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (dim, n) of every block."""
    dim, s = sc.dim, sc["fluid.spacing"]
    pos, vel = [np.zeros((dim, 0))], [np.zeros((dim, 0))]
    for b in sc.blocks:
        p = block_positions(b["lo"], b["hi"], s, b["jitter"], b["seed"])
        pos.append(p)
        vel.append(np.repeat(np.asarray(b["velocity"], float)[:, None], p.shape[1], axis=1))
    return np.concatenate(pos, axis=1), np.concatenate(vel, axis=1)


def nozzle_offsets(direction, radius: float, spacing: float) -> np.ndarray:
    """Lattice offsets (dim, k) in the nozzle disk (segment in 2D) perpendicular to direction."""
    d = np.asarray(direction, float)
    dim = d.size
    m = int(math.floor(radius / spacing + 1e-9))
    ticks = np.arange(-m, m + 1) * spacing
    if dim == 2:
        u = np.array([-d[1], d[0]])
        return u[:, None] * ticks[None, :]
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    a, b = np.meshgrid(ticks, ticks, indexing="ij")
    keep = a**2 + b**2 <= radius**2 * (1 + 1e-9)
    a, b = a[keep], b[keep]
    return u[:, None] * a[None, :] + w[:, None] * b[None, :]


class Emitter:
    """A stream of particles: one nozzle layer every `interval` seconds."""

    def __init__(self, spec: dict, spacing: float):
        self.position = np.asarray(spec["position"], float)
        self.direction = np.asarray(spec["direction"], float)
        self.speed = spec["speed"]
        self.offsets = nozzle_offsets(self.direction, spec["radius"], spacing)
        self.layer = self.offsets.shape[1]
        rate = spec["rate"] if spec["rate"] > 0 else self.layer * self.speed / spacing
        self.rate = rate  # particles / s
        self.interval = self.layer / rate
        self.start, self.stop = spec["start"], spec["stop"]
        self.max_particles = spec["max_particles"] - spec["max_particles"] % max(self.layer, 1)
        self.next_time = self.start  # state (saved in checkpoints)
        self.emitted = 0

    def capacity(self, duration: float) -> int:
        t_end = min(duration, self.stop)
        layers = 0 if t_end < self.start else int(math.floor((t_end - self.start) / self.interval)) + 1
        return min(self.max_particles, layers * self.layer)

    def due(self, t: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Layers (positions, velocities) due by scene time t; advances the state."""
        out = []
        while (t >= self.next_time and self.next_time <= self.stop
               and self.emitted + self.layer <= self.max_particles):
            travel = self.speed * (t - self.next_time)  # the layer has moved since it was due
            pos = self.position[:, None] + self.offsets + (self.direction * travel)[:, None]
            vel = np.repeat((self.direction * self.speed)[:, None], self.layer, axis=1)
            out.append((pos, vel))
            self.emitted += self.layer
            self.next_time += self.interval
        return out

    def get_state(self) -> list[float]:
        return [self.next_time, float(self.emitted)]

    def set_state(self, st) -> None:
        self.next_time, self.emitted = float(st[0]), int(st[1])


def lattice_neighbours(dim: int, h_ratio: float) -> int:
    """Neighbours (excluding itself) of a particle inside a resting lattice."""
    m = int(math.ceil(h_ratio))
    r = np.arange(-m, m + 1)
    g = np.meshgrid(*([r] * dim), indexing="ij")
    d2 = sum(x.astype(float) ** 2 for x in g)
    return int(np.count_nonzero((d2 < h_ratio**2) & (d2 > 0)))
