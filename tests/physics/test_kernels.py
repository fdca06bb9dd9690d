"""Smoothing kernels (sphsim/physics/kernels.py) against the reference constants, exact
integrals and finite differences.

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


# package constant name -> (kernel, quantity) per dim in the reference table
CONSTANT_ROWS = {
    "poly6": {2: ("poly6", "W"), 3: ("poly6", "W")},
    "spiky": {2: ("spiky", "gradW"), 3: ("spiky", "gradW")},
    "visc": {2: ("viscosity", "lapW_linear_form"), 3: ("viscosity", "lapW")},
}


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("name", sorted(CONSTANT_ROWS))
@pytest.mark.parametrize("h", HS)
def test_constants_equal_the_reference_table(dim, name, h):
    kernel, quantity = CONSTANT_ROWS[name][dim]
    # both are the same closed form evaluated in float64: agree to a few ulp
    assert kernels.constants(dim, h)[name] == pytest.approx(
        reference_constant(kernel, quantity, dim, h), rel=1e-13)


@pytest.mark.parametrize("dim", [2, 3])
def test_spiky_paper_uses_the_spiky_constant(dim):
    c = kernels.constants(dim, 0.3)
    assert c["spiky_paper"] == c["spiky"]


def test_constants_reject_other_dimensions():
    with pytest.raises(ValueError):
        kernels.constants(1, 1.0)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
def test_poly6_integrates_to_one(dim, h):
    c = kernels.constants(dim, h)["poly6"]
    w = kernels.w_poly6.py_func
    total = radial_integral(lambda r: w(r * r, h * h, c) * shell(dim, r), h)
    # exact quadrature of a polynomial: only float64 rounding remains
    assert total == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
def test_spiky_gradient_is_that_of_a_normalised_kernel(dim, h):
    # W(r) = int_r^h G(s) ds with W(h) = 0; integrating by parts,
    # int W dV = int_0^h G(r) V_ball(r) dr, which must be 1.
    c = kernels.constants(dim, h)["spiky"]
    g = kernels.g_spiky.py_func
    total = radial_integral(lambda r: g(r, h, c) * ball(dim, r), h)
    assert total == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
def test_spiky_gradient_matches_finite_differences_of_the_reference_kernel(dim, h):
    cw = reference_constant("spiky", "W", dim, h)
    c = kernels.constants(dim, h)["spiky"]

    def w(r):  # the reference spiky kernel, C (h - r)^3
        return cw * (h - r) ** 3

    d = 1e-6 * h
    for r in np.linspace(0.02, 0.98, 25) * h:
        fd = -(w(r + d) - w(r - d)) / (2 * d)
        # central difference: truncation ~ d^2 |W'''| / 6, rounding ~ eps |W| / d: both < 1e-8 relative
        assert kernels.g_spiky.py_func(r, h, c) == pytest.approx(fd, rel=1e-7, abs=1e-9 * c * h * h)


@pytest.mark.parametrize("dim", [2, 3])
def test_spiky_reference_kernel_integrates_to_one(dim):
    h = 0.4
    cw = reference_constant("spiky", "W", dim, h)
    assert radial_integral(lambda r: cw * (h - r) ** 3 * shell(dim, r), h) == pytest.approx(1.0, abs=1e-12)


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
    c = kernels.constants(3, h)["visc"]
    d = 1e-4 * h
    for r in np.linspace(0.1, 0.95, 18) * h:
        d1 = (w(r + d) - w(r - d)) / (2 * d)
        d2 = (w(r + d) - 2 * w(r) + w(r - d)) / (d * d)
        lap = d2 + 2 * d1 / r  # radial Laplacian in 3D
        # second difference: truncation ~ d^2 W''''/12 ~ 1e-8 relative, rounding ~ eps W / d^2 ~ 1e-8
        assert kernels.lap_visc.py_func(r, h, c) == pytest.approx(lap, rel=1e-5)


def test_viscosity_laplacian_2d_is_the_documented_linear_form():
    # No exact 2D counterpart exists (the reference's exact 2D Laplacian is not linear
    # in h - r): the package uses the 3D shape 6/h^3 (h - r) with the 2D kernel constant.
    h = 0.3
    c = kernels.constants(2, h)["visc"]
    assert c == pytest.approx(6 / h**3 * reference_constant("viscosity", "W", 2, h), rel=1e-13)
    assert kernels.lap_visc.py_func(0.25 * h, h, c) == pytest.approx(c * 0.75 * h, rel=1e-15)


@pytest.mark.parametrize("dim", [2, 3])
def test_kernels_vanish_at_the_support_radius(dim):
    h = 0.7
    c = kernels.constants(dim, h)
    assert kernels.w_poly6.py_func(h * h, h * h, c["poly6"]) == 0.0
    assert kernels.w_paper16.py_func(h * h, h**1.6, c["poly6"]) == pytest.approx(0.0, abs=1e-12 * c["poly6"])
    assert kernels.g_spiky.py_func(h, h, c["spiky"]) == 0.0
    assert kernels.g_spiky_paper.py_func(h, h, c["spiky"]) == 0.0
    assert kernels.lap_visc.py_func(h, h, c["visc"]) == 0.0
    # and peak at the centre: poly6 W(0) = C h^6
    assert kernels.w_poly6.py_func(0.0, h * h, c["poly6"]) == pytest.approx(c["poly6"] * h**6, rel=1e-15)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", [0.4, 1.0, 2.0])
def test_paper16_is_not_normalised_exactly_as_documented(dim, h):
    # int_0^h (h^a - r^a)^4 r^(d-1) dr = h^(4a+d) / a * B(d/a, 5), a = 1.6
    a = 1.6
    beta = math.gamma(dim / a) * math.gamma(5) / math.gamma(dim / a + 5)
    surface = 4 * math.pi if dim == 3 else 2 * math.pi
    exact = kernels.constants(dim, h)["poly6"] * surface * h ** (4 * a + dim) / a * beta
    # paper16_integral is a 20000-point midpoint rule: error well below 1e-6 relative
    assert kernels.paper16_integral(dim, h) == pytest.approx(exact, rel=1e-6)
    # eq. 10 as printed is not normalised (0.49-0.78 here), and not even scale-free:
    # its integral grows as h^0.4
    assert abs(exact - 1.0) > 0.2
    assert kernels.paper16_integral(dim, h) / kernels.paper16_integral(dim, 1.0) == pytest.approx(
        h**0.4, rel=1e-6)


@pytest.mark.parametrize("dim", [2, 3])
def test_lattice_sum_is_the_brute_force_sum_and_tends_to_one(dim):
    h, s = 1.0, 0.25
    c = kernels.constants(dim, h)["poly6"]
    ticks = np.arange(-8, 9) * s
    g = np.meshgrid(*([ticks] * dim), indexing="ij")
    r2 = sum(x * x for x in g).ravel()
    brute = float(np.sum(np.where(r2 < h * h, c * (h * h - r2) ** 3, 0.0)))
    assert kernels.lattice_sum(dim, s, h) == pytest.approx(brute, rel=1e-13)
    # a Riemann sum of a normalised, smooth kernel: -> 1 / spacing^dim as the lattice refines
    assert kernels.lattice_sum(dim, s, h) * s**dim == pytest.approx(1.0, abs=2e-3)
    assert kernels.lattice_sum(dim, h / 2, h) * (h / 2) ** dim == pytest.approx(1.0, abs=2e-2)


def test_jitted_kernels_agree_with_their_python_source():
    h = 0.3
    c = kernels.constants(3, h)
    for r in (0.0, 0.05, 0.1, 0.29):
        # fastmath may contract or reorder: agree to a few ulp
        assert kernels.w_poly6(r * r, h * h, c["poly6"]) == pytest.approx(
            kernels.w_poly6.py_func(r * r, h * h, c["poly6"]), rel=1e-14)
        assert kernels.g_spiky(r, h, c["spiky"]) == pytest.approx(
            kernels.g_spiky.py_func(r, h, c["spiky"]), rel=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
@pytest.mark.parametrize("kernel", ["poly6", "paper16"])
def test_density_kernel_gradients_match_finite_differences(kernel, dim, h):
    # kernel.gradient = "density": |grad W| = -dW/dr of the density kernel itself
    c = kernels.constants(dim, h)["poly6"]
    if kernel == "poly6":
        def w(r):
            return kernels.w_poly6.py_func(r * r, h * h, c)

        def g(r):
            return kernels.g_poly6.py_func(r, h * h, c)
    else:
        def w(r):
            return kernels.w_paper16.py_func(r * r, h**1.6, c)

        def g(r):
            return kernels.g_paper16.py_func(r, h**1.6, c)

    d = 1e-6 * h
    peak = max(abs(g(r)) for r in np.linspace(0.01, 0.99, 99) * h)
    for r in np.linspace(0.02, 0.98, 25) * h:
        fd = -(w(r + d) - w(r - d)) / (2 * d)
        # truncation d^2 |W'''| and rounding eps |W| / d: below 1e-7 of the gradient's scale
        assert g(r) == pytest.approx(fd, rel=1e-6, abs=1e-7 * peak)
    assert g(h) == pytest.approx(0.0, abs=1e-12 * peak)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h", HS)
def test_wendland_integrates_to_one_and_its_gradient_matches_finite_differences(dim, h):
    c = kernels.constants(dim, h)["wendland"]
    w = kernels.w_wendland.py_func
    g = kernels.g_wendland.py_func
    # (1 - q)^4 (1 + 4 q) r^(dim-1) is a polynomial in r: exact quadrature
    total = radial_integral(lambda r: np.array([w(x * x, h, c) for x in r]) * shell(dim, r), h)
    assert total == pytest.approx(1.0, abs=1e-12)
    d = 1e-6 * h
    for r in np.linspace(0.02, 0.98, 25) * h:
        fd = -(w((r + d) ** 2, h, c) - w((r - d) ** 2, h, c)) / (2 * d)
        assert g(r, h, c) == pytest.approx(fd, rel=1e-6, abs=1e-9 * c / h)
    assert w(h * h, h, c) == 0.0 and g(h, h, c) == 0.0 and w(0.0, h, c) == pytest.approx(c)
    assert w(4 * h * h, h, c) == 0.0  # zero beyond the support


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kernel", [k for k in kernels.DENSITY_KERNELS if k != "paper16"])
def test_every_normalised_density_kernel_has_a_lattice_density_near_one(kernel, dim):
    # a Riemann sum of a normalised kernel: lattice_sum * spacing^dim -> 1 as h / spacing
    # grows (at h = 2 spacings it is off by 1-4%: poly6 1.5%, Wendland 3.8% in 2D)
    s = 0.1
    assert kernels.lattice_sum(dim, s, 4 * s, kernel) * s**dim == pytest.approx(1.0, abs=2e-3)
    assert kernels.lattice_sum(dim, s, 2 * s, kernel) * s**dim == pytest.approx(1.0, abs=0.05)
