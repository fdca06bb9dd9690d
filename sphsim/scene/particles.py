"""Particles from a scene: lattice blocks and emitter nozzles.

The functions take a resolved scene (scene.loader.Scene, `sc[...]` its values) and
know nothing else of it: the loader validates emitters with them.

Particle centres of a block sit at lo + (i + 1/2) spacing, so a block of
volume V holds V / spacing^dim particles and rest_density * spacing^dim is the
mass that gives the block its rest density.
"""

from __future__ import annotations

import math

import numpy as np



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


def hydrostatic_depth(d, g: float, sc):
    """The depth [m] below the free surface at which fluid lies that, on the resting lattice,
    lay at depth d [m]: the column compressed to the hydrostatic density rho(d), whose
    pressure is the weight above, p = rho0 g d (D = integral of rho0 / rho over the
    lattice depth), for the scene's equation of state."""
    d = np.asarray(d, float)
    if sc["eos.model"] == "linear":  # rho / rho0 = 1 + g d / k
        k = sc["eos.k"]
        return (k / g) * np.log1p(g * d / k)
    gm, c = sc["eos.gamma"], sc["eos.sound_speed"]  # rho / rho0 = (1 + gamma g d / c^2)^(1/gamma)
    a = gm * g / (c * c)
    e = 1.0 - 1.0 / gm
    return ((1.0 + a * d) ** e - 1.0) / (a * e)


def resting(b: dict, sc):
    """(axis, down, base, H, g) of a block that starts at hydrostatic equilibrium
    (block.hydrostatic): it rests on the domain's floor with no velocity and gravity lies
    along an axis; otherwise None."""
    gvec = np.asarray(sc["gravity.g"], float)
    g = float(np.linalg.norm(gvec))
    if not b["hydrostatic"] or g == 0 or any(b["velocity"]):
        return None
    ax = int(np.argmax(np.abs(gvec)))
    if np.count_nonzero(gvec) != 1 or sc["domain.periodic"][ax]:  # (no floor on a periodic axis)
        return None
    down = gvec[ax] < 0
    floor = sc["domain.lo"][ax] if down else sc["domain.hi"][ax]
    base = b["lo"][ax] if down else b["hi"][ax]
    if abs(base - floor) > 1e-9 * max(1.0, abs(floor)) + 1e-6 * sc["fluid.spacing"]:
        return None
    top = b["hi"][ax] if down else b["lo"][ax]
    return ax, down, base, abs(top - base), g


def hydrostatic_start(p: np.ndarray, b: dict, sc) -> np.ndarray:
    """A block's lattice compressed along gravity to its hydrostatic density (the column at
    rest before it is released), when it rests (resting); otherwise p unchanged. An
    incompressible scheme (solver.scheme = 'dfsph') keeps the lattice: its column at rest
    holds the hydrostatic pressure at rest density (resting_pressure)."""
    rest = resting(b, sc)
    if rest is None or sc["solver.scheme"] == "dfsph":
        return p
    ax, down, base, H, g = rest
    zeta = np.abs(p[ax] - base)  # height above the floor on the lattice
    z = hydrostatic_depth(H, g, sc) - hydrostatic_depth(H - zeta, g, sc)
    q = p.copy()
    q[ax] = base + (z if down else -z)
    return q


def resting_pressure(sc) -> np.ndarray:
    """Per initial particle (initial_particles' order), the hydrostatic pressure [Pa]
    rho0 g depth of a block that starts at rest (resting; 0 for the others): where an
    incompressible scheme's solve starts."""
    out = [np.zeros(0)]
    for b in sc.blocks:
        p = block_positions(b["lo"], b["hi"], sc["fluid.spacing"], b["jitter"], b["seed"])
        rest = resting(b, sc)
        if rest is None:
            out.append(np.zeros(p.shape[1]))
        else:
            ax, down, base, H, g = rest
            out.append(sc["fluid.rest_density"] * g * np.clip(H - np.abs(p[ax] - base), 0, None))
    return np.concatenate(out)


def initial_particles(sc) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (dim, n) of every block."""
    dim, s = sc.dim, sc["fluid.spacing"]
    pos, vel = [np.zeros((dim, 0))], [np.zeros((dim, 0))]
    for b in sc.blocks:
        p = hydrostatic_start(block_positions(b["lo"], b["hi"], s, b["jitter"], b["seed"]), b, sc)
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
