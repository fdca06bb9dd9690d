"""Smoothing kernels and their gradients: the registries KERNELS (density kernels) and
GRADIENTS (pressure-gradient kernels: every density kernel's own gradient, and Mueller's
spiky ones).

Every kernel has compact support radius h (Mueller's convention: h is the neighbour radius,
W = 0 for r >= h; q = r / h). An entry holds, side by side:
- `constant(dim, h)`: the normalisation C of W = C f(q), [1/m^dim];
- `w(r2, c)`: f, jitted, the function the density passes call (through `w` below) for a
  squared distance r2 [m^2], with `c` the numbers of `w_constants(dim, h)` in the solver's
  precision (a Python number there would make a float32 pass compute in float64);
- `grad(r, g)`: |grad W| / r [1/m^(dim+2)], jitted, what the force passes call, with `g` from
  `grad_constants(dim, h)` (C included);
- `density_terms(r2, h, dim)` and `magnitude(r, h, dim)`: the same W and |grad W| on numpy
  arrays, for the sums over a resting lattice (the particle mass, the lattice factors) and
  the tests; tests/physics/test_kernels.py holds each entry's two forms against each other,
  against the exact integrals and against finite differences.

Constants: ../shared/reference/mueller2003_kernel_constants.csv.
- poly6        W = C (h^2 - r^2)^3, C = 315/(64 pi h^9) (3D), 4/(pi h^8) (2D) (Mueller 2003)
- paper16      W = C (h^1.6 - r^1.6)^4, C = poly6's: the paper's eq. 10 as printed; it is not
               normalised (its integral is not 1, see `paper16_integral`)
- wendland     W = C (1 - q)^4 (1 + 4 q), C = 21/(2 pi h^3) (3D), 7/(pi h^2) (2D): Wendland's
               C2 (Wendland 1995; Dehnen & Aly 2012); its Fourier transform is positive, so
               with its own gradient it has no pairing instability; the default
- wendland_c4  W = C (1 - q)^6 (1 + 6 q + 35/3 q^2), C = 495/(32 pi h^3) (3D), 9/(pi h^2) (2D)
- cubic        the cubic B-spline (Monaghan & Lattanzio 1985, Monaghan 1992; SPlisHSPlasH's
               default): W = C (1 - 6 q^2 + 6 q^3) for q <= 1/2, 2 C (1 - q)^3 for q > 1/2,
               C = 8/(pi h^3) (3D), 40/(7 pi h^2) (2D)
- spiky        grad W = -G(r) r_vec / r, G = C (h - r)^2, C = 45/(pi h^6) (3D), 30/(pi h^5) (2D)
- spiky_paper  G = C (h - r)^3: the paper's eq. 15 as printed (not the derivative of a kernel)
Only a density kernel's own gradient makes the pressure force the gradient of the elastic
energy, so that it conserves energy (spiky with poly6 does not: docs/stability.md).

To add a kernel: a class here registered in KERNELS and GRADIENTS (its own gradient), its
reference formula and integral in the tests; the scene, `--set`, `sphsim params` and
`bench --accuracy` take its name from the registry.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import inline
from .registry import Registry

KERNELS = Registry("kernel", "density kernel W: rho_i = sum_j m W(r_ij)")
GRADIENTS = Registry("gradient", "pressure-gradient kernel: |grad W| / r")
PI = math.pi


class Kernel:
    """The interface of a density kernel (see the module docstring)."""

    name = ""
    title = ""
    vector = False  # solver/simd.py's density and force blocks implement it (Wendland C2)

    @staticmethod
    def constant(dim: int, h: float) -> float:
        raise NotImplementedError

    @staticmethod
    def w_constants(dim: int, h: float) -> tuple:
        raise NotImplementedError

    @staticmethod
    def grad_constants(dim: int, h: float) -> tuple:
        """g for grad; its last number is the factor the whole gradient scales with (the
        solver divides it by the gradient's lattice factor: kernel.normalise)."""
        raise NotImplementedError


def _dim_constant(dim: int, c3: float, c2: float, h: float) -> float:
    if dim == 3:
        return c3
    if dim == 2:
        return c2
    raise ValueError(f"dim must be 2 or 3, got {dim}")


@KERNELS.register
@GRADIENTS.register
class Poly6(Kernel):
    name = "poly6"
    title = "Mueller's poly6, C (h^2 - r^2)^3"

    @staticmethod
    def constant(dim, h):
        return _dim_constant(dim, 315.0 / (64.0 * PI * h**9), 4.0 / (PI * h**8), h)

    @staticmethod
    def w_constants(dim, h):
        return (h * h, 0.0)

    @staticmethod
    @inline
    def w(r2, c):
        h2, zero = c[0], c[1]
        d = max(h2 - r2, zero)  # branch-free: most candidates fall outside h
        return d * d * d

    @staticmethod
    def grad_constants(dim, h):
        return (h * h, 0.0, 6 * Poly6.constant(dim, h))

    @staticmethod
    @inline
    def grad(r, g):
        """6 C (h^2 - r^2)^2: no division."""
        h2, zero, gp6 = g[0], g[1], g[2]
        d = max(h2 - r * r, zero)
        return gp6 * d * d

    @staticmethod
    def density_terms(r2, h, dim):
        return Poly6.constant(dim, h) * (h * h - r2) ** 3

    @staticmethod
    def magnitude(r, h, dim):
        return 6.0 * Poly6.constant(dim, h) * r * (h * h - r * r) ** 2


@KERNELS.register
@GRADIENTS.register
class Paper16(Kernel):
    name = "paper16"
    title = "the paper's eq. 10 as printed, 315/(64 pi h^9) (h^1.6 - r^1.6)^4 (not normalised)"

    @staticmethod
    def constant(dim, h):
        return Poly6.constant(dim, h)

    @staticmethod
    def w_constants(dim, h):
        return (h * h, h**1.6, 0.8, 0.0)

    @staticmethod
    @inline
    def w(r2, c):
        h2, h16, p08, zero = c[0], c[1], c[2], c[3]
        if r2 < h2:  # (h^1.6 - r^1.6)^4 with r^1.6 = (r^2)^0.8
            d = h16 - r2 ** p08
            d2 = d * d
            return d2 * d2
        return zero

    @staticmethod
    def grad_constants(dim, h):
        return (h**1.6, 0.8, 0.3, 6.4 * Paper16.constant(dim, h))

    @staticmethod
    @inline
    def grad(r, g):
        """6.4 C r^0.6 (h^1.6 - r^1.6)^3 / r."""
        h16, p08, p03, g64 = g[0], g[1], g[2], g[3]
        r2 = r * r
        d = h16 - r2 ** p08
        return g64 * r2 ** p03 * d * d * d / r

    @staticmethod
    def density_terms(r2, h, dim):
        return Paper16.constant(dim, h) * (h**1.6 - r2**0.8) ** 4

    @staticmethod
    def magnitude(r, h, dim):
        return 6.4 * Paper16.constant(dim, h) * r**0.6 * (h**1.6 - r**1.6) ** 3


@KERNELS.register
@GRADIENTS.register
class WendlandC2(Kernel):
    name = "wendland"
    title = "Wendland's C2, C (1 - q)^4 (1 + 4 q)"
    vector = True

    @staticmethod
    def constant(dim, h):
        return _dim_constant(dim, 21.0 / (2.0 * PI * h**3), 7.0 / (PI * h**2), h)

    @staticmethod
    def w_constants(dim, h):
        return (h * h, 1 / (h * h), 1.0, 4.0)

    @staticmethod
    @inline
    def w(r2, c):
        """(1 - q)^4 (1 + 4 q), branch-free: q = 1 beyond h."""
        h2, ih2, one, four = c[0], c[1], c[2], c[3]
        q = np.sqrt(min(r2, h2) * ih2)
        d = one - q
        d2 = d * d
        return d2 * d2 * (one + four * q)

    @staticmethod
    def grad_constants(dim, h):
        return (1 / h, 1.0, 20 * WendlandC2.constant(dim, h) / (h * h))

    @staticmethod
    @inline
    def grad(r, g):
        """20 C (1 - q)^3 / h^2: no division."""
        ih, one, gw4 = g[0], g[1], g[2]
        q = min(r * ih, one)
        d = one - q
        return gw4 * d * d * d

    @staticmethod
    def density_terms(r2, h, dim):
        q = np.sqrt(r2) / h
        return WendlandC2.constant(dim, h) * (1 - q) ** 4 * (1 + 4 * q)

    @staticmethod
    def magnitude(r, h, dim):
        q = r / h
        return 20.0 * WendlandC2.constant(dim, h) * q * (1 - q) ** 3 / h


@KERNELS.register
@GRADIENTS.register
class WendlandC4(Kernel):
    name = "wendland_c4"
    title = "Wendland's C4, C (1 - q)^6 (1 + 6 q + 35/3 q^2)"

    @staticmethod
    def constant(dim, h):
        return _dim_constant(dim, 495.0 / (32.0 * PI * h**3), 9.0 / (PI * h**2), h)

    @staticmethod
    def w_constants(dim, h):
        return (h * h, 1 / (h * h), 1.0, 6.0, 35.0 / 3.0)

    @staticmethod
    @inline
    def w(r2, c):
        h2, ih2, one, six, c35 = c[0], c[1], c[2], c[3], c[4]
        q = np.sqrt(min(r2, h2) * ih2)
        d = one - q
        d2 = d * d
        return d2 * d2 * d2 * (one + q * (six + c35 * q))

    @staticmethod
    def grad_constants(dim, h):
        return (1 / h, 1.0, 5.0, 56.0 * WendlandC4.constant(dim, h) / (3.0 * h * h))

    @staticmethod
    @inline
    def grad(r, g):
        """56/3 C (1 + 5 q) (1 - q)^5 / h^2: no division."""
        ih, one, five, g56 = g[0], g[1], g[2], g[3]
        q = min(r * ih, one)
        d = one - q
        d2 = d * d
        return g56 * (one + five * q) * d2 * d2 * d

    @staticmethod
    def density_terms(r2, h, dim):
        q = np.sqrt(r2) / h
        return WendlandC4.constant(dim, h) * (1 - q) ** 6 * (1 + 6 * q + 35 / 3 * q * q)

    @staticmethod
    def magnitude(r, h, dim):
        q = r / h
        return 56.0 / 3.0 * WendlandC4.constant(dim, h) * q * (1 + 5 * q) * (1 - q) ** 5 / h


@KERNELS.register
@GRADIENTS.register
class CubicSpline(Kernel):
    name = "cubic"
    title = "the cubic B-spline (Monaghan 1992), C (1 - 6 q^2 + 6 q^3) | 2 C (1 - q)^3"

    @staticmethod
    def constant(dim, h):
        return _dim_constant(dim, 8.0 / (PI * h**3), 40.0 / (7.0 * PI * h**2), h)

    @staticmethod
    def w_constants(dim, h):
        return (h * h, 1 / (h * h), 1.0, 0.5, 2.0, 6.0)

    @staticmethod
    @inline
    def w(r2, c):
        h2, ih2, one, half, two, six = c[0], c[1], c[2], c[3], c[4], c[5]
        q = np.sqrt(min(r2, h2) * ih2)  # q = 1 beyond h: 2 (1 - q)^3 = 0
        d = one - q
        if q < half:
            return one - six * q * q * d
        return two * d * d * d

    @staticmethod
    def grad_constants(dim, h):
        return (1 / h, 1.0, 0.5, 2.0, 3.0, 6.0 * CubicSpline.constant(dim, h) / (h * h))

    @staticmethod
    @inline
    def grad(r, g):
        """6 C / h^2 (2 - 3 q) for q < 1/2, 6 C / h^2 (1 - q)^2 / q beyond (q >= 1/2)."""
        ih, one, half, two, three, g6 = g[0], g[1], g[2], g[3], g[4], g[5]
        q = min(r * ih, one)
        if q < half:
            return g6 * (two - three * q)
        d = one - q
        return g6 * d * d / q

    @staticmethod
    def density_terms(r2, h, dim):
        q = np.sqrt(r2) / h
        f = np.where(q < 0.5, 1 - 6 * q * q + 6 * q**3, 2 * np.maximum(1 - q, 0.0) ** 3)
        return CubicSpline.constant(dim, h) * f

    @staticmethod
    def magnitude(r, h, dim):
        q = r / h
        f = np.where(q < 0.5, 6 * q * (2 - 3 * q), 6 * np.maximum(1 - q, 0.0) ** 2)
        return CubicSpline.constant(dim, h) * f / h


@GRADIENTS.register
class Spiky:
    name = "spiky"
    title = "Mueller's spiky gradient, C (h - r)^2"

    @staticmethod
    def constant(dim, h):
        return _dim_constant(dim, 45.0 / (PI * h**6), 30.0 / (PI * h**5), h)

    @staticmethod
    def grad_constants(dim, h):
        return (h, Spiky.constant(dim, h))

    @staticmethod
    @inline
    def grad(r, g):
        h, cg = g[0], g[1]
        d = h - r
        return cg * d * d / r

    @staticmethod
    def magnitude(r, h, dim):
        return Spiky.constant(dim, h) * (h - r) ** 2


@GRADIENTS.register
class SpikyPaper:
    name = "spiky_paper"
    title = "the paper's eq. 15 as printed, C (h - r)^3 (not the gradient of a kernel)"

    @staticmethod
    def constant(dim, h):
        return Spiky.constant(dim, h)

    @staticmethod
    def grad_constants(dim, h):
        return (h, SpikyPaper.constant(dim, h))

    @staticmethod
    @inline
    def grad(r, g):
        h, cg = g[0], g[1]
        d = h - r
        return cg * d * d * d / r

    @staticmethod
    def magnitude(r, h, dim):
        return SpikyPaper.constant(dim, h) * (h - r) ** 3


# what the passes call: w(TERMS, r2, c), grad(TERMS, r, g) (TERMS "... kernel=NAME gradient=NAME")
w = KERNELS.function("w", 2)
grad = GRADIENTS.function("grad", 2)
# the viscosity's gradient (the pressure force's, but spiky for "spiky_paper", not a gradient)
viscous_grad = GRADIENTS.function("grad", 2, key="viscous_gradient")

GRADIENT_CHOICES = ("density", "spiky", "spiky_paper")  # kernel.gradient: "density" = its own


def gradient_name(kernel: str, gradient: str) -> str:
    """The GRADIENTS entry of kernel.density = kernel, kernel.gradient = gradient."""
    return kernel if gradient == "density" else gradient


def viscous_gradient_name(kernel: str, gradient: str) -> str:
    """The gradient the Morris viscosity takes: the pressure force's, but a true gradient
    (spiky for the paper's eq. 15)."""
    name = gradient_name(kernel, gradient)
    return "spiky" if name == "spiky_paper" else name


# ---------------------------------------------------------------------------
# sums over a resting lattice


def lattice_neighbour_offsets(dim: int, spacing: float, h: float):
    """The offsets x (k, dim) [m] and distances r (k,) of a square/cubic lattice point's
    neighbours closer than h (itself excluded)."""
    m = int(math.ceil(h / spacing))
    ax = np.arange(-m, m + 1) * spacing
    g = np.meshgrid(*([ax] * dim), indexing="ij")
    x = np.stack([a.ravel() for a in g], 1)
    r = np.sqrt((x * x).sum(1))
    keep = (r > 0) & (r < h)
    return x[keep], r[keep]


def lattice_sum(dim: int, spacing: float, h: float, kernel: str = "poly6") -> float:
    """sum_j W(|x_j|) over a square/cubic lattice of the given spacing, itself
    included: the density of a resting lattice of unit-mass particles [1/m^dim]."""
    m = int(math.ceil(h / spacing))
    r = np.arange(-m, m + 1) * spacing
    g = np.meshgrid(*([r] * dim), indexing="ij")
    r2 = sum(x * x for x in g).ravel()
    r2 = r2[r2 < h * h]
    return float(np.sum(KERNELS[kernel].density_terms(r2, h, dim)))


def grad_magnitude(dim: int, h: float, r, density: str, gradient: str):
    """|grad W|(r) (numpy) of kernel.gradient = gradient ("density": that of the density
    kernel `density`)."""
    return GRADIENTS[gradient_name(density, gradient)].magnitude(np.asarray(r, float), h, dim)


def morris_lattice_factor(dim: int, spacing: float, h: float, density: str = "wendland",
                          gradient: str = "density") -> float:
    """K = sum_j V y_j^2 |grad W|(r_j) r_j / (r_j^2 + 0.01 h^2) over a resting square/cubic
    lattice (V = 1 / lattice_sum, itself excluded): the Morris viscosity term computes
    K nu lap(v) there (K -> 1 in the continuum limit; at h = 2 spacings K is 0.83-0.91
    in 2D). The solver divides nu by K, as the particle mass is chosen so the lattice
    sits at the rest density: the viscosity is then exactly nu on the lattice, and the
    start-up Poiseuille flow converges to the analytic solution (docs/validation.md)."""
    x, r = lattice_neighbour_offsets(dim, spacing, h)
    V = 1.0 / lattice_sum(dim, spacing, h, density)
    G = GRADIENTS[viscous_gradient_name(density, gradient)].magnitude(r, h, dim)
    return float(np.sum(V * x[:, 1] ** 2 * G * r / (r * r + 0.01 * h * h)))


def gradient_lattice_factor(dim: int, spacing: float, h: float, density: str = "wendland",
                            gradient: str = "density") -> float:
    """G = -sum_j V y_j (grad_i W)_y(r_j) over a resting square/cubic lattice (V = 1 /
    lattice_sum, itself excluded): the discrete pressure gradient of a linear pressure field
    there is G times the true one (G -> 1 in the continuum limit; at h = 2 spacings G is
    0.94 in 2D and 0.95 in 3D with Wendland C2), so a resting column would need a pressure
    1/G times the hydrostatic one. The solver divides the pressure-gradient kernel by G
    (kernel.normalise), as it divides the Morris viscosity by its lattice factor."""
    x, r = lattice_neighbour_offsets(dim, spacing, h)
    V = 1.0 / lattice_sum(dim, spacing, h, density)
    G = grad_magnitude(dim, h, r, density, gradient)
    return float(np.sum(V * x[:, 1] ** 2 * G / r))


def paper16_integral(dim: int, h: float, n: int = 20000) -> float:
    """Integral of the paper's eq. 10 kernel over its support (1 would be normalised)."""
    r = (np.arange(n) + 0.5) * (h / n)
    shell = 4 * math.pi * r * r if dim == 3 else 2 * math.pi * r
    return float(np.sum(Paper16.density_terms(r * r, h, dim) * shell) * (h / n))
