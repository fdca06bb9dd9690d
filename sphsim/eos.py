"""Equations of state: pressure [Pa] from density [kg/m^dim].

- linear (the paper's eq. 11, after Desbrun & Gascuel 1996): p = k (rho - rho0),
  k in m^2/s^2 (k = c^2, c the sound speed)
- tait (weakly compressible water): p = B ((rho / rho0)^gamma - 1), B = rho0 c^2 / gamma
With eos.clamp_negative, p = max(p, 0).
"""

from __future__ import annotations

from numba import prange

from . import layout as L
from .jit import jit, pjit


def eos_function(ch: L.Choices):
    """p(rho) for the scene's equation of state (jitted scalar function)."""
    TAIT = ch.eos == L.EOS_TAIT
    CLAMP = ch.clamp

    @jit
    def eos(rho, prm):
        if TAIT:
            p = prm[L.B] * ((rho / prm[L.RHO0]) ** prm[L.GAMMA] - 1)
        else:
            p = prm[L.K] * (rho - prm[L.RHO0])
        if CLAMP:
            p = max(p, p * 0)
        return p

    return eos


def build_eos_pass(ch: L.Choices):
    eos = eos_function(ch)

    @pjit
    def eos_pass(rho, n, prm, prs):
        for i in prange(n):
            prs[i] = eos(rho[i], prm)

    return eos_pass
