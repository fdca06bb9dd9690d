"""Equations of state: the registry EOS. Pressure p [Pa] from density rho [kg/m^dim].

- linear (the paper's eq. 11, after Desbrun & Gascuel 1996): p = k (rho - rho0), k in
  m^2/s^2 (k = c^2, c the sound speed)
- tait (weakly compressible water): p = B ((rho / rho0)^gamma - 1), B = rho0 c^2 / gamma

An entry holds the law three ways, side by side: `pressure(rho, e)` (jitted; e the numbers of
`constants`, in the solver's precision), what the passes call through `pressure` below; the
elastic energy a unit mass stores, e(rho) = integral from rho0 to rho of p / r^2 dr (numpy,
the energy the pressure force conserves: physics/energy.py); and the hydrostatic
compression of a resting column (the depth at which fluid lies that lay at depth d on the
resting lattice, for a block's hydrostatic start: scene/particles.py). With
eos.clamp_negative the solver takes max(p, 0).
"""

from __future__ import annotations

import numpy as np

from ..jit import inline
from .registry import Registry

EOS = Registry("eos", "equation of state p(rho)")


@EOS.register
class Linear:
    name = "linear"
    title = "p = k (rho - rho0) (the paper's eq. 11)"

    @staticmethod
    def constants(rho0: float, c: float, k: float, gamma: float) -> tuple:
        return (rho0, k)

    @staticmethod
    @inline
    def pressure(rho, e):
        rho0, k = e[0], e[1]
        return k * (rho - rho0)

    @staticmethod
    def specific_energy(rho, rho0: float, c: float, k: float, gamma: float):
        return k * (np.log(rho / rho0) + rho0 / rho - 1)

    @staticmethod
    def hydrostatic_depth(d, g: float, rho0: float, c: float, k: float, gamma: float):
        """rho / rho0 = 1 + g d / k (p = rho0 g d)."""
        return (k / g) * np.log1p(g * d / k)


@EOS.register
class Tait:
    name = "tait"
    title = "p = B ((rho / rho0)^gamma - 1), B = rho0 c^2 / gamma"

    @staticmethod
    def constants(rho0: float, c: float, k: float, gamma: float) -> tuple:
        return (rho0, rho0 * c * c / gamma, gamma, 1.0)

    @staticmethod
    @inline
    def pressure(rho, e):
        rho0, B, gamma, one = e[0], e[1], e[2], e[3]
        return B * ((rho / rho0) ** gamma - one)

    @staticmethod
    def specific_energy(rho, rho0: float, c: float, k: float, gamma: float):
        B = rho0 * c * c / gamma
        return B * ((rho ** (gamma - 1) / rho0**gamma - 1 / rho0) / (gamma - 1) + 1 / rho
                    - 1 / rho0)

    @staticmethod
    def hydrostatic_depth(d, g: float, rho0: float, c: float, k: float, gamma: float):
        """rho / rho0 = (1 + gamma g d / c^2)^(1/gamma) (p = rho0 g d)."""
        a = gamma * g / (c * c)
        e = 1.0 - 1.0 / gamma
        return ((1.0 + a * d) ** e - 1.0) / (a * e)


# what the passes call: pressure(TERMS, rho, e) (TERMS "... eos=NAME ...")
pressure = EOS.function("pressure", 2)
