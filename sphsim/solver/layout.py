"""Compile-time choices and the run-time parameter vector shared by the passes.

`Choices` holds what a scene fixes when the step is compiled (dimension,
kernels, equation of state, viscosity model, wall model, periodic axes,
obstacles). Each pass is built by a factory from a Choices, so no pass
branches on options per particle and a term the scene does not use is not
compiled in. Numeric constants (h, mass, stiffness, ...) travel at run time in
the small array `prm` (indices below), so scenes that differ only in numbers
share compiled (and cached) code.

Neighbour-list entries are `j | (S << 28)`: particle j (below 2^28), and S, a
bit mask of the axes across whose nearest wall j is mirrored (0: j itself).
The list is one flat array; particle i's row is nbr[off[i]:off[i] + nl[i]] (the
rows packed one after another in chunks of the particle order, so the list follows
the mean row and the passes read it as one stream: grid.plan_regions). The row
holds every entry closer than the list cutoff (1 + kernel.skin) h at the last
build: first the real particles (S = 0, its entries :nr[i]), then the wall ghosts
(entries nr[i]:nl[i]), so the loops over real neighbours carry no mirror code;
each segment holds its entries closer than h first (nn[i] and ng[i] of them).
Without periodic axes (half_pairs) the real segment holds only the particles j > i:
the search scans only the cells from i's on, and the density and force passes
compute each pair once, by its lower index, for both. With periodic axes it holds
every j other than i. i itself is never listed (the density adds its own term). The
nearest wall on an axis is the nearer of the two (the same rule in every pass),
mirrored across when within the cutoff.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..physics import kernels
from ..scene.loader import Scene

# indices into prm
H, H2, H16, MASS, CW, CG, CL, RHO0, K, B, GAMMA, EPS, NU, ETA2 = range(14)
DLO = 14  # 14, 15, 16: domain low corner
DHI = 17  # 17, 18, 19: domain high corner
G = 20  # 20, 21, 22: gravity
REST, DELTA, VMAX2, RHOMAX, IH2 = 23, 24, 25, 26, 27
HC, HC2, SKIN2 = 28, 29, 30  # list cutoff (1 + skin) h, its square, (skin h / 2)^2
IH = 31  # 1 / h
# constants in the solver's precision: in numba a float32 times a Python number
# (2 * x, x * 0) is a float64, which made float32 scenes compute in float64
ZERO, ONE, FOUR, TINY, TINY2, GW4, GP6, P08, INF, G64, P03 = range(32, 43)
AVA, AVB, AVETA2 = 43, 44, 45  # artificial viscosity: alpha c h / 2, beta h^2 / 2, 0.01 h^2
NPRM = 46

REACH = 1  # cells are at least h / REACH wide, stencils span 2 REACH + 1 cells (1 measured fastest)
JBITS = 28
JMASK = (1 << JBITS) - 1
MAX_PARTICLES = 1 << JBITS

EOS_LINEAR, EOS_TAIT = 0, 1
VISC_NONE, VISC_MUELLER, VISC_MORRIS = 0, 1, 2


class Choices(NamedTuple):
    dim: int
    density_kernel: int  # index into kernels.DENSITY_KERNELS
    gradient_kernel: int  # index into kernels.GRADIENT_KERNELS
    eos: int
    clamp: bool
    variational: bool  # forces.pressure: p_i/rho_i^2 + p_j/rho_j^2 (else (p_i + p_j)/(rho_i rho_j))
    artificial: bool  # Monaghan's artificial viscosity (viscosity.alpha or beta > 0)
    visc: int
    mirror: bool  # ghost particles across walls
    noslip: bool
    periodic: tuple  # 3 bools (padded)
    obstacles: bool


def half_pairs(ch: "Choices") -> bool:
    """Whether the lists hold each pair once and the density and force passes compute
    it once (grid.chunk_plan): not with periodic axes, whose wrap-around pairs join
    the two ends of the particle order (the chunks would be as long as the domain)."""
    return not any(ch.periodic[:ch.dim])


def vector_density(ch: "Choices") -> bool:
    """Whether the list density takes a row's real entries eight at a time
    (simd.density8_3d: 3D, half pairs, Wendland C2), reading the neighbours' positions
    from the packed rows: the update pass and the list build's reorder then keep the
    packed rows' position slots equal to the positions (Stepper.moved)."""
    return ch.dim == 3 and half_pairs(ch) and ch.density_kernel == kernels.DENSITY_KERNELS.index(
        "wendland")


def choices_from_scene(sc: Scene) -> Choices:
    dim = sc.dim
    per = tuple(sc["domain.periodic"]) + (False,) * (3 - dim)
    return Choices(
        dim=dim,
        density_kernel=kernels.DENSITY_KERNELS.index(sc["kernel.density"]),
        gradient_kernel=kernels.GRADIENT_KERNELS.index(sc["kernel.gradient"]),
        eos=(EOS_LINEAR, EOS_TAIT)[("linear", "tait").index(sc["eos.model"])],
        clamp=bool(sc["eos.clamp_negative"]),
        variational=sc["forces.pressure"] == "variational",
        artificial=sc["viscosity.alpha"] > 0 or sc["viscosity.beta"] > 0,
        visc=("none", "mueller", "morris").index(sc["viscosity.model"]),
        mirror=sc["domain.walls"] == "mirror" and not all(per[:dim]),
        noslip=sc["domain.slip"] == "no",
        periodic=per,
        obstacles=bool(sc.obstacles),
    )


def param_vector(sc: Scene, dtype) -> np.ndarray:
    dim, h = sc.dim, sc["fluid.h"]
    c = kernels.constants(dim, h)
    prm = np.zeros(NPRM, dtype=np.float64)
    prm[H], prm[H2], prm[H16], prm[IH2], prm[IH] = h, h * h, h**1.6, 1 / (h * h), 1 / h
    prm[ZERO], prm[ONE], prm[FOUR], prm[P08], prm[INF] = 0.0, 1.0, 4.0, 0.8, np.inf
    prm[TINY] = 1e-6 * h  # the separation given to coincident particles
    prm[TINY2] = prm[TINY] ** 2
    skin = sc["kernel.skin"] * h
    prm[HC], prm[HC2], prm[SKIN2] = h + skin, (h + skin) ** 2, (skin / 2) ** 2
    prm[MASS] = sc["fluid.mass"]
    prm[CW] = c["poly6"]
    # "density" uses the density kernel's constant (CW); CG stays spiky's (Morris viscosity)
    prm[CG] = c.get(sc["kernel.gradient"], c["spiky"])
    prm[CL] = c["visc"]
    prm[RHO0] = sc["fluid.rest_density"]
    cs = sc["eos.sound_speed"]
    prm[K] = sc["eos.k"] if sc["eos.k"] is not None else cs * cs
    prm[GAMMA] = sc["eos.gamma"]
    prm[B] = prm[RHO0] * cs * cs / prm[GAMMA]
    prm[EPS] = sc["viscosity.epsilon"]
    # Morris: nu / (the term's lattice sum), exact on the resting lattice (kernels.py)
    prm[NU] = sc["viscosity.nu"] / kernels.morris_lattice_factor(
        dim, sc["fluid.spacing"], h, sc["kernel.density"], sc["kernel.gradient"])
    prm[ETA2] = 0.01 * h * h
    prm[DLO:DLO + dim] = sc["domain.lo"]
    prm[DHI:DHI + dim] = sc["domain.hi"]
    prm[G:G + dim] = sc["gravity.g"]
    prm[REST] = sc["domain.restitution"]
    prm[DELTA] = 1e-3 * sc["fluid.spacing"]
    prm[VMAX2] = (sc["watch.max_speed"] * cs) ** 2
    prm[RHOMAX] = sc["watch.max_density_ratio"] * prm[RHO0]
    if sc["kernel.density"] == "wendland":
        prm[CW] = c["wendland"]
    prm[GW4] = 20 * prm[CW] / (h * h)  # Wendland C2: |grad W| / r = GW4 (1 - q)^3
    prm[GP6] = 6 * prm[CW]  # poly6: |grad W| / r = GP6 (h^2 - r^2)^2
    prm[G64], prm[P03] = 6.4 * prm[CW], 0.3  # paper16: |grad W| = G64 (r^2)^0.3 (h^1.6 - r^1.6)^3
    # Monaghan's Pi_ij = (-alpha c mu + beta mu^2) / rho_ij, mu = h v.r / (r^2 + 0.01 h^2),
    # 1 / rho_ij the mean of 1 / rho_i and 1 / rho_j (forces.force_segment)
    prm[AVA] = 0.5 * sc["viscosity.alpha"] * cs * h
    prm[AVB] = 0.5 * sc["viscosity.beta"] * h * h
    prm[AVETA2] = 0.01 * h * h
    if sc["kernel.normalise"]:
        # the pressure gradient divided by its lattice factor (kernels.gradient_lattice_factor);
        # the Morris term, which uses the same gradient constants, keeps its own normalisation
        gf = kernels.gradient_lattice_factor(dim, sc["fluid.spacing"], h, sc["kernel.density"],
                                             sc["kernel.gradient"])
        for k in (GW4, GP6, G64, CG):
            prm[k] /= gf
        prm[NU] *= gf
    return prm.astype(dtype)
