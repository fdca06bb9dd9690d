"""Equations of state: pressure [Pa] from density [kg/m^dim].

- linear (the paper's eq. 11, after Desbrun & Gascuel 1996): p = k (rho - rho0),
  k in m^2/s^2 (k = c^2, c the sound speed)
- tait (weakly compressible water): p = B ((rho / rho0)^gamma - 1), B = rho0 c^2 / gamma
With eos.clamp_negative, p = max(p, 0).
"""

from __future__ import annotations

from numba import prange

from . import layout as L
from ..jit import jit, pjit


@jit
def pressure(rho, prm, tait, clamp):
    """p(rho); tait and clamp are the scene's choices (constants where called)."""
    if tait:
        p = prm[L.B] * ((rho / prm[L.RHO0]) ** prm[L.GAMMA] - prm[L.ONE])
    else:
        p = prm[L.K] * (rho - prm[L.RHO0])
    if clamp:
        p = max(p, prm[L.ZERO])
    return p


def build_eos_pass(ch: L.Choices):
    TAIT = ch.eos == L.EOS_TAIT
    CLAMP = ch.clamp

    @pjit
    def eos_pass(rho, n, prm, prs):
        for i in prange(n):
            prs[i] = pressure(rho[i], prm, TAIT, CLAMP)

    return eos_pass
