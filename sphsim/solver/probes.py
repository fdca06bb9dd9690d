"""Probes, gauges and wall forces: the scene's measurements, sampled while the run goes.

Every measurement is a set of sample points; one compiled pass (build_probe_pass) takes
the kernel sums of the particles around each point over the grid of the last list build,
and the Sampler turns them into the values the output stores (/probes, io/writer.py):

- a [[probe]]: the Shepard average sum_j V_j W f_j / sum_j V_j W (V_j = m / rho_j) of
  pressure, density or velocity at its point;
- a [[gauge]]: its vertical line sampled every quarter spacing; the level is the highest
  height where the fluid fraction sum_j V_j W crosses 0.5 (1 inside, about 0.5 at a free
  surface);
- a [[force]]: its wall patch on cells of one spacing, the pressure sampled at each
  cell's centre as a probe's, times its area, summed.

A point within half a spacing of a wall samples half a spacing into the fluid: the
particles nearest a wall sit half a spacing from it, and there the kernel average has the
fluid (and, with mirror walls, its ghosts) on all sides. With mirror walls the ghosts count
as the density pass counts them: the point's mirror images across the walls within h take
the real particles' sums (pressure and density only: the velocity average is the real
particles'). Where the fluid fraction is below DRY, a probe reads pressure 0 (air) and NaN
for the other fields, so a splash that grazes a sensor does not read as a full-weight
pressure (DualSPHysics's measuring tool has the same limit).

The pass costs nothing when a scene has no measurements (it is not compiled, the sampler
is not made) and little when it has: one thread per point, over the cells within
h + the largest displacement since the build (the particles' cells are those of the last
build, so the reach covers how far they have moved since).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from . import layout as L
from .geometry import mirror_point
from ..jit import jit, pjit
from ..physics import kernels
from ..scene.params import PROBE_FIELDS

DRY = 0.5  # the fluid fraction below which a point is out of the water
NSUM = 7  # sums per point: fraction, V W p, V W rho, real fraction, V W v (3)


@jit
def cell_range(x, r, o, inv, n):
    """The cells along one axis within r of x: (first, last), clipped to the grid (r may be
    inf: the whole axis)."""
    a = min(max((x - r - o) * inv, 0.0), n - 1.0)
    b = min(max((x + r - o) * inv, 0.0), n - 1.0)
    return int(a), int(b)


def build_probe_pass(ch: L.Choices):
    """The probe pass for a scene's choices: sums[q] = the NSUM kernel sums at points[q]
    (float64, (k, 3)), over the particles within h, their mirror images across the walls
    within h of the point included where ch.mirror (the first two sums and the third)."""
    T = ch.terms
    DIM = ch.dim
    MIRROR = ch.mirror
    NS = 8 if DIM == 3 else 4  # subsets of the axes a point is mirrored across

    @pjit
    def probe_pass(P, cells, n, prm, reach, points, sums):
        """P: state.Particles, cells: state.Cells of the last build; reach (m): h plus the
        largest displacement since that build."""
        pos, vel, rho, prs = P.pos, P.vel, P.density, P.pressure
        cstart, gi, gf = cells.start, cells.shape, cells.frame
        h = np.float64(prm[L.H])
        h2 = h * h
        vc = np.float64(prm[L.MASS]) * np.float64(prm[L.CW])  # V_j W = m C w / rho_j
        kc = L.block(prm, L.KERNEL)
        nx, ny = gi[0], gi[1]
        for q in prange(points.shape[0]):
            px = points[q, 0]
            py = points[q, 1]
            pz = points[q, 2]
            # the nearer wall on each axis, and which are within h (the ghosts' walls)
            wx = prm[L.DLO] if px - prm[L.DLO] < prm[L.DHI] - px else prm[L.DHI]
            wy = prm[L.DLO + 1] if py - prm[L.DLO + 1] < prm[L.DHI + 1] - py else prm[L.DHI + 1]
            wz = prm[L.DLO + 2] if pz - prm[L.DLO + 2] < prm[L.DHI + 2] - pz else prm[L.DHI + 2]
            near = 0
            if MIRROR:
                near = (1 * (abs(px - wx) < h) + 2 * (abs(py - wy) < h) +
                        4 * (DIM == 3 and abs(pz - wz) < h))
            s0 = 0.0
            sp = 0.0
            sr = 0.0
            s0r = 0.0
            vx = 0.0
            vy = 0.0
            vz = 0.0
            for S in range(NS):
                if S & ~near:
                    continue
                ix, iy, iz = mirror_point(px, py, pz, S, wx, wy, wz, DIM)
                xa, xb = cell_range(ix, reach, gf[0], gf[3], gi[0])
                ya, yb = cell_range(iy, reach, gf[1], gf[4], gi[1])
                za, zb = 0, 0
                if DIM == 3:
                    za, zb = cell_range(iz, reach, gf[2], gf[5], gi[2])
                for cz in range(za, zb + 1):
                    for cy in range(ya, yb + 1):
                        row = (cz * ny + cy) * nx
                        for j in range(cstart[row + xa], cstart[row + xb + 1]):
                            dx = ix - pos[0, j]
                            dy = iy - pos[1, j]
                            r2 = dx * dx + dy * dy
                            if DIM == 3:
                                dz = iz - pos[2, j]
                                r2 += dz * dz
                            if r2 < h2:
                                w = vc * kernels.w(T, r2, kc) / rho[j]
                                s0 += w
                                sp += w * prs[j]
                                sr += w * rho[j]
                                if S == 0:
                                    s0r += w
                                    vx += w * vel[0, j]
                                    vy += w * vel[1, j]
                                    if DIM == 3:
                                        vz += w * vel[2, j]
            sums[q, 0] = s0
            sums[q, 1] = sp
            sums[q, 2] = sr
            sums[q, 3] = s0r
            sums[q, 4] = vx
            sums[q, 5] = vy
            sums[q, 6] = vz

    return probe_pass


def into_fluid(x: float, lo: float, hi: float, s: float) -> float:
    """A coordinate within half a spacing s of a wall (or on it) moved half a spacing into
    the domain from that wall."""
    if x - lo < 0.5 * s:
        return lo + 0.5 * s
    if hi - x < 0.5 * s:
        return hi - 0.5 * s
    return x


def up_axis(g) -> int:
    """The vertical axis: the one gravity acts along most (y without gravity)."""
    g = np.abs(np.asarray(g, float))
    return int(np.argmax(g)) if g.max() > 0 else 1


class Sampler:
    """The scene's probes, gauges and forces: their sample points, the pass, and the samples
    taken since the writer last took them (take). Items: dicts with name, kind, unit, shape
    and the attributes the output stores."""

    def __init__(self, scene, passes_choices: L.Choices):
        sc = scene
        dim, s = sc.dim, sc["fluid.spacing"]
        lo, hi = np.asarray(sc["domain.lo"], float), np.asarray(sc["domain.hi"], float)
        self.dim = dim
        self.rate = sc["probes.rate"]
        self.items: list[dict] = []
        pts: list[np.ndarray] = []
        k = 0

        def add(item, points):
            nonlocal k
            points = np.asarray(points, float).reshape(-1, dim)
            item["rows"] = slice(k, k + len(points))
            k += len(points)
            pts.append(points)
            self.items.append(item)

        for p in sc.probes:
            at = [into_fluid(x, lo[a], hi[a], s) for a, x in enumerate(p["at"])]
            add(dict(name=p["name"], kind="probe", field=p["field"],
                     unit=PROBE_FIELDS[p["field"]].replace("dim", str(dim)), shape=(),
                     attrs=dict(at=p["at"], sampled_at=at)), [at])
        up = up_axis(sc["gravity.g"])
        self.up = up
        for g in sc.gauges:
            heights = np.arange(lo[up] + 0.25 * s, hi[up], 0.25 * s)
            line = np.tile(np.asarray(g["at"], float), (len(heights), 1))
            line[:, up] = heights
            for a in range(dim):  # (a line on a side wall looks half a spacing in)
                if a != up:
                    line[:, a] = into_fluid(line[0, a], lo[a], hi[a], s)
            add(dict(name=g["name"], kind="gauge", field="level", unit="m", shape=(),
                     attrs=dict(at=g["at"], line_at=line[0].tolist(), axis=up,
                                step=0.25 * s, floor=float(lo[up])),
                     heights=heights), line)
        for f in sc.forces:
            flo, fhi = np.asarray(f["lo"], float), np.asarray(f["hi"], float)
            w = int(np.flatnonzero(flo == fhi)[0])
            on_lo = abs(flo[w] - lo[w]) <= abs(flo[w] - hi[w])
            # the force on the wall points out of the fluid: -axis on the low wall
            normal = np.zeros(dim)
            normal[w] = -1.0 if on_lo else 1.0
            axes = [a for a in range(dim) if a != w]
            centres, area = [], 1.0
            for a in axes:  # cells of about one spacing along each axis of the patch
                m = max(1, int(round((fhi[a] - flo[a]) / s)))
                d = (fhi[a] - flo[a]) / m
                centres.append(flo[a] + d * (np.arange(m) + 0.5))
                area *= d
            grid = np.stack(np.meshgrid(*centres, indexing="ij"), -1).reshape(-1, len(axes))
            pts_f = np.zeros((len(grid), dim))
            pts_f[:, w] = lo[w] + 0.5 * s if on_lo else hi[w] - 0.5 * s
            pts_f[:, axes] = grid
            add(dict(name=f["name"], kind="force", field="force",
                     unit="N" if dim == 3 else "N/m", shape=(dim,),
                     attrs=dict(lo=f["lo"], hi=f["hi"], normal=normal.tolist(),
                                cell_area=area, cells=len(grid),
                                area=float(area * len(grid))),
                     normal=normal, cell_area=area), pts_f)
        pts3 = np.zeros((k, 3))
        if k:
            pts3[:, :dim] = np.concatenate(pts)
        self.points = pts3
        self.sums = np.zeros((k, NSUM))
        self.next_slot = 0  # the next sample is the first at or after next_slot / rate
        self.times: list[float] = []
        self.steps: list[int] = []
        self.values: dict[str, list] = {it["name"]: [] for it in self.items}
        self._pass = build_probe_pass(passes_choices)

    def __len__(self) -> int:
        return len(self.items)

    def slot(self, t: float) -> int:
        """The last 1 / rate that scene time t has reached (a run's clock is a sum of steps:
        it lands on a frame time to within round-off, on either side)."""
        return math.floor(t * self.rate + 1e-9)

    def due(self, t: float) -> bool:
        return self.rate <= 0 or self.slot(t) >= self.next_slot

    def sample(self, stepper, t: float, step: int) -> None:
        """Take one sample of every item from the stepper's state at scene time t."""
        reach = stepper.prm.dtype.type(float(stepper.prm[L.H]) + math.sqrt(stepper.moved2))
        self._pass(stepper.particles, stepper.cells, stepper.n, stepper.prm, np.float64(reach),
                   self.points, self.sums)
        self.times.append(t)
        self.steps.append(step)
        for it in self.items:
            self.values[it["name"]].append(self.value(it, self.sums[it["rows"]]))
        if self.rate > 0:
            self.next_slot = self.slot(t) + 1

    def value(self, it: dict, sums: np.ndarray):
        """An item's value from its points' sums."""
        frac = sums[:, 0]
        wet = frac >= DRY
        if it["kind"] == "gauge":
            # the highest wet point, and the crossing between it and the one above
            k = np.flatnonzero(wet)
            if not k.size:
                return float(it["attrs"]["floor"])
            k = k[-1]
            z = it["heights"]
            if k + 1 >= len(z):
                return float(z[-1])
            f0, f1 = frac[k], frac[k + 1]
            return float(z[k] + (z[k + 1] - z[k]) * (f0 - DRY) / (f0 - f1))
        p = np.where(wet, sums[:, 1] / np.where(wet, frac, 1.0), 0.0)
        if it["kind"] == "force":
            return (p.sum() * it["cell_area"]) * it["normal"]
        fld = it["field"]
        if fld == "pressure":
            return float(p[0])
        if not wet[0]:
            return math.nan
        if fld == "density":
            return float(sums[0, 2] / frac[0])
        v = sums[0, 4:4 + self.dim] / sums[0, 3] if sums[0, 3] > 0 else np.full(self.dim, np.nan)
        if fld == "speed":
            return float(np.sqrt((v ** 2).sum()))
        return float(v["xyz".index(fld[-1])])

    def take(self):
        """The samples since the last take: (times, steps, {name: array}); clears them."""
        times = np.asarray(self.times, float)
        steps = np.asarray(self.steps, np.int64)
        vals = {}
        for it in self.items:
            v = self.values[it["name"]]
            vals[it["name"]] = np.asarray(v, float).reshape((len(v),) + it["shape"])
            v.clear()
        self.times.clear()
        self.steps.clear()
        return times, steps, vals

    def restart(self, t: float) -> None:
        """After a resume at scene time t: the next sample is the first after t."""
        self.take()
        self.next_slot = self.slot(t) + 1 if self.rate > 0 else 0
