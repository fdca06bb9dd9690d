"""Forms of the pressure force: the registry PRESSURE_FORMS.

a_i = -sum_j f_ij (x_i - x_j), f_ij = m (term_i + term_j) [/ (rho_i rho_j)] |grad W| / r:
- variational: term = p / rho^2, a_i = -sum_j m (p_i/rho_i^2 + p_j/rho_j^2) grad W_ij, the
  gradient of the elastic energy of summed densities (Monaghan 1992; Price 2012), so the
  pressure force conserves energy; the default
- sum: term = p, a_i = -sum_j m (p_i + p_j) / (rho_i rho_j) grad W_ij, sphsim 0.1's form (with
  the paper's k halved, its eq. 13); it does net work around a sloshing cycle
  (docs/stability.md)
Both are -grad p / rho in the interior and antisymmetric in i and j (momentum is conserved).
`term` is what the density pass packs into each particle's row for its neighbours; `force`
is f_ij over |grad W| / r.
"""

from __future__ import annotations

from ..jit import inline
from .registry import Registry

PRESSURE_FORMS = Registry("pressure", "form of the pressure force")


@PRESSURE_FORMS.register
class Variational:
    name = "variational"
    title = "p_i/rho_i^2 + p_j/rho_j^2 (conserves energy)"

    @staticmethod
    @inline
    def term(p, rinv):
        return p * rinv * rinv

    @staticmethod
    @inline
    def force(m, ti, tj, inv, g):
        return m * (ti + tj) * g


@PRESSURE_FORMS.register
class Sum:
    name = "sum"
    title = "(p_i + p_j) / (rho_i rho_j)"

    @staticmethod
    @inline
    def term(p, rinv):
        return p

    @staticmethod
    @inline
    def force(m, ti, tj, inv, g):
        return m * (ti + tj) * inv * g


# what the passes call (TERMS "... pressure=NAME ..."): term(TERMS, p, 1/rho), and
# force(TERMS, m, term_i, term_j, 1 / (rho_i rho_j), |grad W| / r)
term = PRESSURE_FORMS.function("term", 2)
force = PRESSURE_FORMS.function("force", 5)
