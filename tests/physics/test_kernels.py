"""Smoothing kernels (sphsim/physics/kernels.py: every entry of KERNELS and GRADIENTS) against
the reference constants, exact integrals, finite differences and their own numpy form.

Reference: ../shared/reference/mueller2003_kernel_constants.csv (3D: the paper's
constants; 2D: derived by exact integration). The reference kernel shapes used
here (W of spiky and viscosity) are written out independently of the package.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from sphsim.physics import kernels
from sphsim.physics.kernels import GRADIENTS, KERNELS
from sphsim.physics.viscosity import Mueller

# the reference lives next to the checkout (../shared/reference); tests/data holds a copy
# so the suite also runs from a checkout without it
SHARED = Path(__file__).resolve().parents[3] / "shared" / "reference" / "mueller2003_kernel_constants.csv"
COPY = Path(__file__).resolve().parents[1] / "data" / "mueller2003_kernel_constants.csv"
REFERENCE = SHARED if SHARED.exists() else COPY

HS = (0.037, 0.4, 1.0, 2.5)  # support radii [m]: the constants must scale correctly with h

# Gauss-Legendre on [0, h] is exact for polynomials of degree < 2 * 24; every
# integrand below (kernel x r^(dim-1)) is a polynomial of degree <= 9.
_X, _WQ = np.polynomial.legendre.leggauss(24)


def radial_integral(f, h):
    """int_0^h f(r) dr by Gauss-Legendre."""
    r = 0.5 * h * (_X + 1.0)
    return float(0.5 * h * np.sum(_WQ * f(r)))


def shell(dim, r):
    return 4 * math.pi * r**2 if dim == 3 else 2 * math.pi * r


def ball(dim, r):
    return 4 / 3 * math.pi * r**3 if dim == 3 else math.pi * r**2


def reference_rows():
    with open(REFERENCE, newline="") as f:
        lines = [line for line in f if not line.startswith("#")]
    return list(csv.DictReader(lines))


def reference_constant(kernel, quantity, dim, h):
    for row in reference_rows():
        if (row["kernel"], row["quantity"], int(row["dim"])) == (kernel, quantity, dim):
            expr = row["constant_C"].split("[")[0].split(";")[0].strip()
            return eval(expr.replace("^", "**"), {"pi": math.pi, "h": h})  # noqa: S307 - our own file
    raise KeyError((kernel, quantity, dim))


@pytest.mark.skipif(not SHARED.exists(), reason="no ../shared/reference next to this checkout")
def test_the_copy_of_the_reference_table_is_current():
    assert COPY.read_bytes() == SHARED.read_bytes()


# the registries' entries: every density kernel and its own gradient, and the spiky ones
NORMALISED = [k.name for k in KERNELS if k.name != "paper16"]


def w_of(kernel, dim, h):
    """W(r) [1/m^dim] of a registered kernel, from the jitted function the passes call."""
    e = KERNELS[kernel]
    c = tuple(float(x) for x in e.w_constants(dim, h))
    C = e.constant(dim, h)
    return lambda r: C * e.w(float(r) * float(r), c)


def g_of(name, dim, h):
    """|grad W|(r) of a registered gradient, from the jitted grad (|grad W| / r) the passes
    call."""
    e = GRADIENTS[name]
    g = tuple(float(x) for x in e.grad_constants(dim, h))
    return lambda r: e.grad(float(r), g) * float(r)


def integral(f, dim, h):
    """int_0^h f(r) shell(r) dr, by Gauss-Legendre on [0, h/2] and [h/2, h] (exact for a
    piecewise polynomial kernel with its knot at h/2, the cubic spline's)."""
    total = 0.0
    for a, b in ((0.0, 0.5 * h), (0.5 * h, h)):
        r = a + 0.5 * (b - a) * (_X + 1.0)
        total += 0.5 * (b - a) * float(np.sum(_WQ * np.array([f(x) for x in r]) * shell(dim, r)))
    return total


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
@pytest.mark.parametrize("kernel", NORMALISED)
def test_every_normalised_kernel_integrates_to_one(kernel, dim, h):
    # exact quadrature of (piecewise) polynomials in r: only float64 rounding remains
    assert integral(w_of(kernel, dim, h), dim, h) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
@pytest.mark.parametrize("kernel", [k.name for k in KERNELS])
def test_every_kernels_own_gradient_matches_finite_differences(kernel, dim, h):
    # kernel.gradient = "density": |grad W| = -dW/dr of the density kernel itself, the
    # jitted grad against central differences of the jitted w
    w, g = w_of(kernel, dim, h), g_of(kernel, dim, h)
    d = 1e-6 * h
    peak = max(abs(g(r)) for r in np.linspace(0.01, 0.99, 99) * h)
    for r in np.linspace(0.02, 0.98, 25) * h:
        if abs(r - 0.5 * h) < 2 * d:
            continue  # (the cubic spline's knot: its second derivative jumps there)
        fd = -(w(r + d) - w(r - d)) / (2 * d)
        # truncation d^2 |W'''| and rounding eps |W| / d: below 1e-7 of the gradient's scale
        assert g(r) == pytest.approx(fd, rel=1e-6, abs=1e-7 * peak)
    assert g(h) == pytest.approx(0.0, abs=1e-12 * peak)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("name", [k.name for k in KERNELS])
def test_the_jitted_kernel_and_its_numpy_form_agree(name, dim):
    # each entry's two forms, the solver's (w, grad) and the lattice sums' (density_terms,
    # magnitude), are the same function to a few ulp
    h = 0.37
    e = KERNELS[name]
    r = np.linspace(0.0, 1.2, 61) * h
    inside = r < h
    jit_w = np.array([w_of(name, dim, h)(x) for x in r])
    np_w = np.where(inside, e.density_terms(np.minimum(r, h) ** 2, h, dim), 0.0)
    np.testing.assert_allclose(jit_w, np_w, rtol=1e-12, atol=1e-14 * np.abs(np_w).max())
    rr = r[(r > 0) & inside]
    jit_g = np.array([g_of(name, dim, h)(x) for x in rr])
    np.testing.assert_allclose(jit_g, e.magnitude(rr, h, dim), rtol=1e-11,
                               atol=1e-13 * np.abs(jit_g).max())


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("name", [k.name for k in KERNELS])
def test_kernels_vanish_at_and_beyond_the_support_radius(name, dim):
    h = 0.7
    w = w_of(name, dim, h)
    scale = KERNELS[name].constant(dim, h)
    assert w(h) == pytest.approx(0.0, abs=1e-12 * scale)
    assert w(2 * h) == pytest.approx(0.0, abs=1e-12 * scale)
    assert w(0.0) > 0


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
def test_constants_equal_the_reference_table(dim, h):
    # both are the same closed form evaluated in float64: agree to a few ulp
    assert KERNELS["poly6"].constant(dim, h) == pytest.approx(
        reference_constant("poly6", "W", dim, h), rel=1e-13)
    assert GRADIENTS["spiky"].constant(dim, h) == pytest.approx(
        reference_constant("spiky", "gradW", dim, h), rel=1e-13)
    assert GRADIENTS["spiky_paper"].constant(dim, h) == GRADIENTS["spiky"].constant(dim, h)
    lap = reference_constant("viscosity", "lapW" if dim == 3 else "lapW_linear_form", dim, h)
    assert Mueller.laplacian_constant(dim, h) == pytest.approx(lap, rel=1e-13)


def test_constants_reject_other_dimensions():
    with pytest.raises(ValueError):
        KERNELS["wendland"].constant(1, 1.0)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
def test_spiky_gradient_is_that_of_a_normalised_kernel(dim, h):
    # W(r) = int_r^h G(s) ds with W(h) = 0; integrating by parts,
    # int W dV = int_0^h G(r) V_ball(r) dr, which must be 1.
    g = g_of("spiky", dim, h)
    r = 0.5 * h * (_X + 1.0)
    total = 0.5 * h * float(np.sum(_WQ * np.array([g(x) for x in r]) * ball(dim, r)))
    assert total == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
def test_spiky_gradient_matches_finite_differences_of_the_reference_kernel(dim, h):
    cw = reference_constant("spiky", "W", dim, h)
    g = g_of("spiky", dim, h)

    def w(r):  # the reference spiky kernel, C (h - r)^3
        return cw * (h - r) ** 3

    d = 1e-6 * h
    c = GRADIENTS["spiky"].constant(dim, h)
    for r in np.linspace(0.02, 0.98, 25) * h:
        fd = -(w(r + d) - w(r - d)) / (2 * d)
        # central difference: truncation ~ d^2 |W'''| / 6, rounding ~ eps |W| / d: < 1e-8 relative
        assert g(r) == pytest.approx(fd, rel=1e-7, abs=1e-9 * c * h * h)


@pytest.mark.parametrize("dim", [2, 3])
def test_spiky_reference_kernel_integrates_to_one(dim):
    h = 0.4
    cw = reference_constant("spiky", "W", dim, h)
    assert radial_integral(lambda r: cw * (h - r) ** 3 * shell(dim, r), h) == pytest.approx(
        1.0, abs=1e-12)


def visc_w(dim, h):
    c = reference_constant("viscosity", "W", dim, h)
    return lambda r: c * (-(r**3) / (2 * h**3) + r**2 / h**2 + h / (2 * r) - 1)


@pytest.mark.parametrize("dim", [2, 3])
def test_viscosity_reference_kernel_integrates_to_one(dim):
    h = 0.4
    w = visc_w(dim, h)  # W r^(dim-1) is a polynomial: the 1/r singularity cancels
    assert radial_integral(lambda r: w(r) * shell(dim, r), h) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("h", HS)
def test_viscosity_laplacian_3d_matches_finite_differences(h):
    w = visc_w(3, h)
    c = Mueller.laplacian_constant(3, h)
    d = 1e-4 * h
    for r in np.linspace(0.1, 0.95, 18) * h:
        d1 = (w(r + d) - w(r - d)) / (2 * d)
        d2 = (w(r + d) - 2 * w(r) + w(r - d)) / (d * d)
        lap = d2 + 2 * d1 / r  # radial Laplacian in 3D
        # second difference: truncation ~ d^2 W''''/12 ~ 1e-8 relative, rounding ~ eps W / d^2
        assert c * (h - r) == pytest.approx(lap, rel=1e-5)


def test_viscosity_laplacian_2d_is_the_documented_linear_form():
    # No exact 2D counterpart exists (the reference's exact 2D Laplacian is not linear
    # in h - r): the package uses the 3D shape 6/h^3 (h - r) with the 2D kernel constant.
    h = 0.3
    assert Mueller.laplacian_constant(2, h) == pytest.approx(
        6 / h**3 * reference_constant("viscosity", "W", 2, h), rel=1e-13)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", [0.4, 1.0, 2.0])
def test_paper16_is_not_normalised_exactly_as_documented(dim, h):
    # int_0^h (h^a - r^a)^4 r^(d-1) dr = h^(4a+d) / a * B(d/a, 5), a = 1.6
    a = 1.6
    beta = math.gamma(dim / a) * math.gamma(5) / math.gamma(dim / a + 5)
    surface = 4 * math.pi if dim == 3 else 2 * math.pi
    exact = KERNELS["paper16"].constant(dim, h) * surface * h ** (4 * a + dim) / a * beta
    # paper16_integral is a 20000-point midpoint rule: error well below 1e-6 relative
    assert kernels.paper16_integral(dim, h) == pytest.approx(exact, rel=1e-6)
    # eq. 10 as printed is not normalised (0.49-0.78 here), and not even scale-free:
    # its integral grows as h^0.4
    assert abs(exact - 1.0) > 0.2
    assert kernels.paper16_integral(dim, h) / kernels.paper16_integral(dim, 1.0) == pytest.approx(
        h**0.4, rel=1e-6)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kernel", [k.name for k in KERNELS])
def test_lattice_sum_is_the_brute_force_sum(kernel, dim):
    h, s = 1.0, 0.25
    w = w_of(kernel, dim, h)
    ticks = np.arange(-8, 9) * s
    g = np.meshgrid(*([ticks] * dim), indexing="ij")
    r = np.sqrt(sum(x * x for x in g).ravel())
    brute = sum(w(x) for x in r if x < h)
    assert kernels.lattice_sum(dim, s, h, kernel) == pytest.approx(brute, rel=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kernel", NORMALISED)
def test_every_normalised_density_kernel_has_a_lattice_density_near_one(kernel, dim):
    # a Riemann sum of a normalised kernel: lattice_sum * spacing^dim -> 1 as h / spacing
    # grows (at h = 2 spacings it is off by 1-7%: poly6 1.5%, Wendland C2 3.8% in 2D, C4 6.7%
    # in 3D)
    s = 0.1
    assert kernels.lattice_sum(dim, s, 4 * s, kernel) * s**dim == pytest.approx(1.0, abs=2e-3)
    assert kernels.lattice_sum(dim, s, 2 * s, kernel) * s**dim == pytest.approx(1.0, abs=0.08)
