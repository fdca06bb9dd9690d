"""Smoothing kernels (after Mueller et al. 2003) as small pure functions.

All kernels have compact support radius h (Mueller's convention: h is the
neighbour radius, not half of it). Each is a scalar function of r^2 or r and
of a constant C that depends on h and the dimension (`constants`). They run
both jitted (inside the passes) and from plain Python (tests, docs).

Constants: ../shared/reference/mueller2003_kernel_constants.csv.
- poly6      W = C (h^2 - r^2)^3,          C = 315/(64 pi h^9) (3D), 4/(pi h^8) (2D)
- paper16    W = C (h^1.6 - r^1.6)^4,      C = 315/(64 pi h^9): the paper's eq. 10 as printed;
             it is not normalised (its integral is not 1, see `paper16_integral`), the
             2D variant uses the 2D poly6 constant.
- wendland   W = C (1 - q)^4 (1 + 4 q), q = r/h, C = 21/(2 pi h^3) (3D), 7/(pi h^2) (2D):
             Wendland's C2 kernel (Wendland 1995; Dehnen & Aly 2012). Its Fourier transform is
             positive, so with its own gradient it has no pairing instability; the default.
- spiky      grad W = -G(r) r_vec / r,     G = C (h - r)^2, C = 45/(pi h^6) (3D), 30/(pi h^5) (2D)
- spiky_paper G = C (h - r)^3: the paper's eq. 15 as printed (not the derivative of a kernel).
- density    G = -dW/dr of the density kernel itself: poly6 6 C r (h^2 - r^2)^2, paper16
             6.4 C r^0.6 (h^1.6 - r^1.6)^3 (C the density kernel's constant). Only this
             pairing makes the pressure force the gradient of the elastic energy, so the
             pressure force conserves energy; spiky with poly6 does not (docs/stability.md).
- viscosity  lap W = C (h - r),            C = 45/(pi h^6) (3D); 2D: 20/(pi h^5), the 3D shape
             with the 2D kernel normalisation (the exact 2D Laplacian is not linear).
"""

import math

import numpy as np

from ..jit import jit

DENSITY_KERNELS = ("poly6", "paper16", "wendland")
GRADIENT_KERNELS = ("spiky", "spiky_paper", "density")


def constants(dim: int, h: float) -> dict:
    """Kernel constants for support radius h [m] in `dim` dimensions."""
    pi = math.pi
    if dim == 3:
        return dict(poly6=315.0 / (64.0 * pi * h**9), spiky=45.0 / (pi * h**6),
                    wendland=21.0 / (2.0 * pi * h**3),
                    spiky_paper=45.0 / (pi * h**6), visc=45.0 / (pi * h**6))
    if dim == 2:
        return dict(poly6=4.0 / (pi * h**8), spiky=30.0 / (pi * h**5),
                    wendland=7.0 / (pi * h**2),
                    spiky_paper=30.0 / (pi * h**5), visc=20.0 / (pi * h**5))
    raise ValueError(f"dim must be 2 or 3, got {dim}")


@jit
def w_poly6(r2, h2, c):
    d = h2 - r2
    return c * d * d * d


@jit
def w_paper16(r2, h16, c):
    # (h^1.6 - r^1.6)^4 with r^1.6 = (r^2)^0.8
    d = h16 - r2 ** 0.8
    d2 = d * d
    return c * d2 * d2


@jit
def g_spiky(r, h, c):
    """|grad W| of the spiky kernel; grad W = -g_spiky * r_vec / r."""
    d = h - r
    return c * d * d


@jit
def g_spiky_paper(r, h, c):
    d = h - r
    return c * d * d * d


@jit
def g_poly6(r, h2, c):
    """|grad W| of poly6 (c: the poly6 constant)."""
    d = h2 - r * r
    return 6.0 * c * r * d * d


@jit
def g_paper16(r, h16, c):
    """|grad W| of the paper's eq. 10 kernel (c: its constant)."""
    d = h16 - (r * r) ** 0.8
    return 6.4 * c * (r * r) ** 0.3 * d * d * d


@jit
def w_wendland(r2, h, c):
    """Wendland C2: c (1 - q)^4 (1 + 4 q), q = r / h (zero for r >= h)."""
    q = min(np.sqrt(r2) / h, 1.0)
    d = 1.0 - q
    d2 = d * d
    return c * d2 * d2 * (1.0 + 4.0 * q)


@jit
def g_wendland(r, h, c):
    """|grad W| of Wendland C2: 20 c q (1 - q)^3 / h."""
    q = min(r / h, 1.0)
    d = 1.0 - q
    return 20.0 * c * q * d * d * d / h


@jit
def lap_visc(r, h, c):
    return c * (h - r)


def grad_magnitude(dim: int, h: float, r, density: str, gradient: str):
    """|grad W|(r) (numpy) of a pressure-gradient choice: 'spiky', 'spiky_paper', or
    'density' (the gradient of the density kernel `density`)."""
    import numpy as np

    c = constants(dim, h)
    r = np.asarray(r, float)
    if gradient == "spiky":
        return c["spiky"] * (h - r) ** 2
    if gradient == "spiky_paper":
        return c["spiky_paper"] * (h - r) ** 3
    if density == "wendland":
        q = r / h
        return 20.0 * c["wendland"] * q * (1 - q) ** 3 / h
    if density == "paper16":
        return 6.4 * c["poly6"] * r**0.6 * (h**1.6 - r**1.6) ** 3
    return 6.0 * c["poly6"] * r * (h * h - r * r) ** 2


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
    G = grad_magnitude(dim, h, r, density, "spiky" if gradient == "spiky_paper" else gradient)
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
    c = constants(dim, h)["poly6"]
    total = 0.0
    dr = h / n
    for k in range(n):
        r = (k + 0.5) * dr
        shell = 4 * math.pi * r * r if dim == 3 else 2 * math.pi * r
        total += w_paper16.py_func(r * r, h**1.6, c) * shell * dr
    return total


def lattice_sum(dim: int, spacing: float, h: float, kernel: str = "poly6") -> float:
    """sum_j W(|x_j|) over a square/cubic lattice of the given spacing, itself
    included: the density of a resting lattice of unit-mass particles [1/m^dim]."""
    import numpy as np

    c = constants(dim, h)["poly6"]
    m = int(math.ceil(h / spacing))
    r = np.arange(-m, m + 1) * spacing
    g = np.meshgrid(*([r] * dim), indexing="ij")
    r2 = sum(x * x for x in g).ravel()
    r2 = r2[r2 < h * h]
    if kernel == "paper16":
        return float(np.sum(c * (h**1.6 - r2**0.8) ** 4))
    if kernel == "wendland":
        q = np.sqrt(r2) / h
        return float(np.sum(constants(dim, h)["wendland"] * (1 - q) ** 4 * (1 + 4 * q)))
    return float(np.sum(c * (h * h - r2) ** 3))
