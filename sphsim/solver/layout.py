"""Compile-time choices, the run-time parameter vector, and the layout of the solver's
arrays, shared by the passes.

`Choices` holds what a scene fixes when the step is compiled: the dimension, the name of
each physical term (the registries of sphsim/physics: kernel, gradient, eos, pressure form,
viscosity, artificial viscosity), the wall model, the periodic axes, obstacles. Each pass
is built by a factory from a Choices: the names reach the passes as one literal string
(`Choices.terms`, physics/registry.Terms), which compiles each term's call into a direct
call of the chosen function, so no pass branches on options per particle and a term the
scene does not use is not compiled in. Numeric constants (h, mass, stiffness, ...) travel
at run time in the small array `prm` (the positions below, and a block of BLOCK numbers per
term, each filled by its entry's `constants`), so scenes that differ only in numbers share
compiled (and cached) code.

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

from ..jit import inline, jit
from ..physics import kernels
from ..physics.diffusion import DIFFUSION
from ..physics.eos import EOS
from ..physics.kernels import GRADIENTS, KERNELS
from ..physics.viscosity import ARTIFICIAL, VISCOSITIES
from ..scene.loader import Scene

# positions in prm of the numbers every pass may read (in the solver's precision: in numba
# a float32 times a Python number, 2 * x, is a float64, which made float32 scenes compute
# in float64)
H, IH, H2, IH2 = 0, 1, 2, 3  # h, 1 / h, h^2, 1 / h^2
MASS, RHO0, CW = 4, 5, 6  # particle mass, rest density, the density kernel's constant C
ZERO, ONE, FOUR, INF = 7, 8, 9, 10
TINY, TINY2 = 11, 12  # the separation given to coincident particles, and its square
HC, HC2, SKIN2 = 13, 14, 15  # list cutoff (1 + skin) h, its square, (skin h / 2)^2
REST, DELTA = 16, 17  # wall restitution, the wall's clearance (1e-3 spacing)
VMAX2, RHOMAX = 18, 19  # the watch's limits: (max_speed c)^2, max_density_ratio rho0
DLO, DHI, G = 20, 23, 26  # three each: the domain's low and high corners, gravity
DT_LAST = 29  # the last step's dt (s): the continuity equation's density update (density.py)
BLOCK = 8  # numbers of each term's block
KERNEL, GRADIENT, EOS_AT, VISCOSITY, ARTIFICIAL_AT, DIFFUSION_AT = 32, 40, 48, 56, 64, 72
NPRM = 80  # (the terms' blocks above, BLOCK numbers each)

REACH = 1  # cells are at least h / REACH wide, stencils span 2 REACH + 1 cells (1 measured fastest)
JBITS = 28
JMASK = (1 << JBITS) - 1
MAX_PARTICLES = 1 << JBITS

# packed particle rows (density.pack_row): x, y, (z,) vx, vy, (vz,) pressure term, 1/rho[, rho in
# 2D]: 8 slots in 3D, one 32-byte row in float32, one vector load in simd.py's blocks
PACK = 8
ACC_SLOTS = 4  # slots of a 3D acceleration row: x, y, z and a spare (one 4-slot vector)


@jit
def pack_slots(dim):
    """The pressure-term, 1/rho and rho slots of a packed row (rho: 2D only)."""
    return 2 * dim, 2 * dim + 1, 2 * dim + 2


@jit
def acc_width(dim):
    """Slots of an acceleration row: in 3D four (the vector force block, simd.force8_3d,
    adds a row as one 4-slot load and store; the 4th slot stays 0), in 2D two."""
    return ACC_SLOTS if dim == 3 else dim


@inline
def block(prm, at):
    """A term's block prm[at:at + BLOCK] as a tuple (read once per particle: a loop that
    also stores would reload each number for every neighbour, as LLVM cannot tell the
    arrays apart; the numbers a term does not use are never loaded)."""
    return (prm[at], prm[at + 1], prm[at + 2], prm[at + 3], prm[at + 4], prm[at + 5],
            prm[at + 6], prm[at + 7])


class Choices(NamedTuple):
    dim: int
    kernel: str  # physics.kernels.KERNELS
    gradient: str  # physics.kernels.GRADIENTS: the pressure force's (the kernel's own: its name)
    eos: str  # physics.eos.EOS
    clamp: bool  # negative pressures clamped to 0
    pressure: str  # physics.pressure.PRESSURE_FORMS
    viscosity: str  # physics.viscosity.VISCOSITIES
    artificial: str  # physics.viscosity.ARTIFICIAL
    mirror: bool  # ghost particles across walls
    noslip: bool
    periodic: tuple  # 3 bools (padded)
    obstacles: bool
    continuity: bool = False  # density.method = "continuity": drho/dt integrated
    diffusion: str = "none"  # physics.diffusion.DIFFUSION

    @property
    def terms(self) -> str:
        """The names of the terms, as the literal the passes carry (physics/registry.Terms)."""
        return (f"kernel={self.kernel} gradient={self.gradient} "
                f"viscous_gradient={'spiky' if self.gradient == 'spiky_paper' else self.gradient} "
                f"eos={self.eos} pressure={self.pressure} viscosity={self.viscosity} "
                f"artificial={self.artificial} diffusion={self.diffusion}")


def half_pairs(ch: "Choices") -> bool:
    """Whether the lists hold each pair once and the density and force passes compute
    it once (grid.chunk_plan): not with periodic axes, whose wrap-around pairs join
    the two ends of the particle order (the chunks would be as long as the domain)."""
    return not any(ch.periodic[:ch.dim])


def vector_density(ch: "Choices") -> bool:
    """Whether the list density takes a row's real entries eight at a time
    (simd.density8_3d: 3D, half pairs, a kernel the blocks implement: Wendland C2), reading
    the neighbours' positions from the packed rows: the update pass and the list build's
    reorder then keep the packed rows' position slots equal to the positions
    (Stepper.moved)."""
    return (ch.dim == 3 and half_pairs(ch) and KERNELS[ch.kernel].vector and
            not ch.continuity)  # (the blocks do not sum drho/dt)


def choices_from_scene(sc: Scene) -> Choices:
    dim = sc.dim
    per = tuple(sc["domain.periodic"]) + (False,) * (3 - dim)
    return Choices(
        dim=dim,
        kernel=sc["kernel.density"],
        gradient=kernels.gradient_name(sc["kernel.density"], sc["kernel.gradient"]),
        eos=sc["eos.model"],
        clamp=bool(sc["eos.clamp_negative"]),
        pressure=sc["forces.pressure"],
        viscosity=sc["viscosity.model"],
        artificial="monaghan" if sc["viscosity.alpha"] > 0 or sc["viscosity.beta"] > 0 else "none",
        mirror=sc["domain.walls"] == "mirror" and not all(per[:dim]),
        noslip=sc["domain.slip"] == "no",
        periodic=per,
        obstacles=bool(sc.obstacles),
        continuity=sc["density.method"] == "continuity",
        diffusion=sc["density.diffusion"],
    )


def _fill(prm, at: int, values) -> None:
    values = tuple(values)
    if len(values) > BLOCK:
        raise ValueError(f"a term takes at most {BLOCK} numbers, got {len(values)}")
    prm[at:at + len(values)] = values


def param_vector(sc: Scene, dtype) -> np.ndarray:
    """prm for a scene: the common numbers, then each chosen term's block (its entry's
    constants), computed in float64 and then rounded to the solver's precision."""
    ch = choices_from_scene(sc)
    dim, h = sc.dim, sc["fluid.h"]
    prm = np.zeros(NPRM, dtype=np.float64)
    prm[H], prm[IH], prm[H2], prm[IH2] = h, 1 / h, h * h, 1 / (h * h)
    prm[ZERO], prm[ONE], prm[FOUR], prm[INF] = 0.0, 1.0, 4.0, np.inf
    prm[TINY] = 1e-6 * h
    prm[TINY2] = prm[TINY] ** 2
    skin = sc["kernel.skin"] * h
    prm[HC], prm[HC2], prm[SKIN2] = h + skin, (h + skin) ** 2, (skin / 2) ** 2
    prm[MASS] = sc["fluid.mass"]
    prm[RHO0] = rho0 = sc["fluid.rest_density"]
    prm[CW] = KERNELS[ch.kernel].constant(dim, h)
    _fill(prm, KERNEL, KERNELS[ch.kernel].w_constants(dim, h))
    grad = list(GRADIENTS[ch.gradient].grad_constants(dim, h))
    gf = 1.0
    if sc["kernel.normalise"]:
        # the pressure gradient divided by its lattice factor (kernels.gradient_lattice_factor);
        # the Morris term, which takes the same gradient constants, keeps its own normalisation
        gf = kernels.gradient_lattice_factor(dim, sc["fluid.spacing"], h, sc["kernel.density"],
                                             sc["kernel.gradient"])
        grad[-1] /= gf
    _fill(prm, GRADIENT, grad)
    cs = sc["eos.sound_speed"]
    k = sc["eos.k"] if sc["eos.k"] is not None else cs * cs
    _fill(prm, EOS_AT, EOS[ch.eos].constants(rho0, cs, k, sc["eos.gamma"]))
    nu = 0.0
    if ch.viscosity == "morris":
        # nu over the term's lattice sum: exact on the resting lattice (physics/kernels.py)
        nu = sc["viscosity.nu"] / kernels.morris_lattice_factor(
            dim, sc["fluid.spacing"], h, sc["kernel.density"], sc["kernel.gradient"])
        if sc["kernel.normalise"]:
            nu *= gf
    _fill(prm, VISCOSITY, VISCOSITIES[ch.viscosity].constants(dim, h, rho0,
                                                               sc["viscosity.epsilon"], nu))
    _fill(prm, ARTIFICIAL_AT, ARTIFICIAL[ch.artificial].constants(h, cs, sc["viscosity.alpha"],
                                                                  sc["viscosity.beta"]))
    gamma, b = (sc["eos.gamma"], rho0 * cs * cs / sc["eos.gamma"]) if ch.eos == "tait" else (
        1.0, rho0 * k)
    _fill(prm, DIFFUSION_AT, DIFFUSION[ch.diffusion].constants(h, cs, sc["density.delta"], rho0,
                                                               b, 1.0 / gamma))
    prm[DLO:DLO + dim] = sc["domain.lo"]
    prm[DHI:DHI + dim] = sc["domain.hi"]
    prm[G:G + dim] = sc["gravity.g"]
    prm[REST] = sc["domain.restitution"]
    prm[DELTA] = 1e-3 * sc["fluid.spacing"]
    prm[VMAX2] = (sc["watch.max_speed"] * cs) ** 2
    prm[RHOMAX] = sc["watch.max_density_ratio"] * rho0
    return prm.astype(dtype)
