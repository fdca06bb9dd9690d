"""Viscosity: the registries VISCOSITIES (the physical models, one chosen) and ARTIFICIAL
(Monaghan's artificial viscosity, added to any model). Accelerations [m/s^2] of particle i
from a neighbour j, for a pair at distance r [m], separation x_ij = x_i - x_j, velocities
v_i, v_j [m/s], densities rho [kg/m^dim], mass m [kg]:

- mueller (the paper's eqs. 17-18): a_i = eps m (v_j - v_i) / (rho_i rho_j) lap W_ij,
  lap W = C (h - r), C = 45/(pi h^6) (3D), 20/(pi h^5) (2D: the 3D shape with the 2D
  normalisation, docs/physics.md); eps [Pa s]
- morris (Morris et al. 1997, mu = rho nu): a_i = m nu (rho_i + rho_j) / (rho_i rho_j)
  (x_ij . grad_i W_ij) / (r^2 + 0.01 h^2) v_ij, with nu divided by the term's sum over the
  resting lattice (kernels.morris_lattice_factor), so the term is nu lap(v) there
- monaghan (artificial, Monaghan 1992): a_i = -m Pi_ij grad_i W_ij for approaching pairs
  (v_ij . x_ij < 0), Pi_ij = (-alpha c mu_ij + beta mu_ij^2) / rho_ij, mu_ij = h v_ij . x_ij /
  (r^2 + 0.01 h^2), 1 / rho_ij the mean of 1 / rho_i and 1 / rho_j, with the pressure
  force's gradient

`add(t, ...)` returns t plus the pair's acceleration of i (t and it: their components;
the sum written as the formula reads, so its rounding is the formula's), given the
viscous gradient's |grad W| / r (kernels.viscous_grad, which the force pass computes once
a pair); `constants` the numbers it takes, in the solver's precision where the passes
call it.
"""

from __future__ import annotations

import math

from ..jit import inline
from .registry import Registry

VISCOSITIES = Registry("viscosity", "physical viscosity model")
ARTIFICIAL = Registry("artificial", "artificial viscosity")


@VISCOSITIES.register
class NoViscosity:
    name = "none"
    title = "none"

    @staticmethod
    def constants(dim, h, rho0, eps, nu) -> tuple:
        return ()

    @staticmethod
    @inline
    def add(t, m, inv, r, vi, vj, rho_i, rho_j, k, gv):
        return t  # (never called: the force pass leaves the term out; it must type)


@VISCOSITIES.register
class Mueller:
    name = "mueller"
    title = "Mueller's, eps m (v_j - v_i) / (rho_i rho_j) lap W (the paper's eq. 18)"

    @staticmethod
    def laplacian_constant(dim: int, h: float) -> float:
        return 45.0 / (math.pi * h**6) if dim == 3 else 20.0 / (math.pi * h**5)

    @staticmethod
    def constants(dim, h, rho0, eps, nu) -> tuple:
        return (eps, Mueller.laplacian_constant(dim, h), h)

    @staticmethod
    @inline
    def add(t, m, inv, r, vi, vj, rho_i, rho_j, k, gv):
        eps, cl, h = k[0], k[1], k[2]
        f = eps * m * inv * (cl * (h - r))
        return t[0] + f * (vj[0] - vi[0]), t[1] + f * (vj[1] - vi[1]), t[2] + f * (vj[2] - vi[2])


@VISCOSITIES.register
class Morris:
    name = "morris"
    title = "Morris et al. 1997, nu (converges to the Navier-Stokes viscous term)"

    @staticmethod
    def constants(dim, h, rho0, eps, nu) -> tuple:
        """nu here is already divided by the lattice factor (the solver's layout)."""
        return (nu, 0.01 * h * h)

    @staticmethod
    @inline
    def add(t, m, inv, r, vi, vj, rho_i, rho_j, k, gv):
        """gv: the viscous gradient's |grad W| / r (kernels.viscous_grad)."""
        nu, eta2 = k[0], k[1]
        f = m * nu * (rho_i + rho_j) * inv * gv * (r * r) / (r * r + eta2)
        return t[0] - f * (vi[0] - vj[0]), t[1] - f * (vi[1] - vj[1]), t[2] - f * (vi[2] - vj[2])


@ARTIFICIAL.register
class NoArtificial:
    name = "none"
    title = "none"

    @staticmethod
    def constants(h, c, alpha, beta) -> tuple:
        return ()

    @staticmethod
    @inline
    def force(m, vr, r, rinv_i, rinv_j, k, gval):
        return r - r  # (never called: the force pass leaves the term out; it must type)


@ARTIFICIAL.register
class Monaghan:
    name = "monaghan"
    title = "Monaghan 1992, alpha and beta"

    @staticmethod
    def constants(h, c, alpha, beta) -> tuple:
        """alpha c h / 2, beta h^2 / 2 (the 1/2: the mean of 1/rho_i and 1/rho_j), 0.01 h^2."""
        return (0.5 * alpha * c * h, 0.5 * beta * h * h, 0.01 * h * h)

    @staticmethod
    @inline
    def force(m, vr, r, rinv_i, rinv_j, k, gval):
        """The factor f of the pair's acceleration f x_ij, for vr = v_ij . x_ij < 0; gval the
        pressure gradient's |grad W| / r."""
        ava, avb, aveta2 = k[0], k[1], k[2]
        mu = vr / (r * r + aveta2)
        return m * (avb * mu - ava) * mu * (rinv_i + rinv_j) * gval


# what the passes call (TERMS "... viscosity=NAME artificial=NAME viscous_gradient=NAME")
add = VISCOSITIES.function("add", 10)
artificial_force = ARTIFICIAL.function("force", 7)
