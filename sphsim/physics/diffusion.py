"""Density diffusion: the registry DIFFUSION, the term a continuity-equation density
(density.method = "continuity") adds to drho_i/dt to damp the acoustic noise of weakly
compressible SPH (delta-SPH):

    D_i = delta h c sum_j psi_ij . grad_i W_ij V_j,   V_j = m / rho_j,

for a pair of real particles (not wall ghosts: DualSPHysics applies it between fluid
particles only). With psi_ij = 2 d_ij (x_j - x_i) / |x_ij|^2, psi . grad_i W = 2 d_ij G,
G = |grad W| / r (kernels.grad), so the pair adds 2 delta h c d_ij G m / rho_j, where d_ij:

- molteni (Molteni & Colagrossi 2009): d_ij = rho_j - rho_i. In a column at rest it
  diffuses the hydrostatic density gradient itself, so a resting tank's bottom pressure
  drifts (the known defect that Antuono's and Fourtakas's forms remove);
- fourtakas (Fourtakas et al. 2019, as DualSPHysics uses it): d_ij = (rho_j - rho_i) -
  (rho^H_j - rho^H_i), the difference less its hydrostatic part, rho^H_j - rho^H_i =
  rho0 ((1 + rho0 g z_ij / B)^(1/gamma) - 1), g z_ij = -g . (x_i - x_j), B = rho0 c^2 /
  gamma (Tait; gamma = 1, B = rho0 k for the linear EOS): zero in a column at rest.

(Antuono et al. 2010's form subtracts the renormalised density gradients of both particles,
which needs a gradient pass of its own: not implemented.)

`pair(rho_i, rho_j, gz, k)` returns 2 delta h c d_ij (kg/m^dim m^2/s), gz = -g . x_ij
[m^2/s^2]; `constants` the numbers it takes.
"""

from __future__ import annotations

from ..jit import inline
from .registry import Registry

DIFFUSION = Registry("diffusion", "density diffusion")


@DIFFUSION.register
class NoDiffusion:
    name = "none"
    title = "none"

    @staticmethod
    def constants(h, c, delta, rho0, b, inv_gamma) -> tuple:
        return ()

    @staticmethod
    @inline
    def pair(rho_i, rho_j, gz, k):
        return rho_i - rho_i  # (never called: the pass leaves the term out; it must type)


@DIFFUSION.register
class Molteni:
    name = "molteni"
    title = "Molteni & Colagrossi 2009, d_ij = rho_j - rho_i"

    @staticmethod
    def constants(h, c, delta, rho0, b, inv_gamma) -> tuple:
        return (2.0 * delta * h * c,)

    @staticmethod
    @inline
    def pair(rho_i, rho_j, gz, k):
        return k[0] * (rho_j - rho_i)


@DIFFUSION.register
class Fourtakas:
    name = "fourtakas"
    title = "Fourtakas et al. 2019, the difference less its hydrostatic part"

    @staticmethod
    def constants(h, c, delta, rho0, b, inv_gamma) -> tuple:
        return (2.0 * delta * h * c, rho0, rho0 / b, inv_gamma, 1.0)

    @staticmethod
    @inline
    def pair(rho_i, rho_j, gz, k):
        return k[0] * ((rho_j - rho_i) - k[1] * ((k[4] + k[2] * gz) ** k[3] - k[4]))


pair = DIFFUSION.function("pair", 4)
