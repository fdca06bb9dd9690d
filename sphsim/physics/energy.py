"""Energy of a particle state: kinetic, potential and the elastic energy the equation of
state stores, the quantity the pressure force conserves (the energy watch of the solver,
the conservation metrics of bench and the tests).

Units: J in 3D, J per metre in 2D (densities in kg/m^dim)."""

from __future__ import annotations

import numpy as np

from .kernels import gradient_lattice_factor


def eos_of(scene) -> dict:
    """The equation-of-state constants of a scene, for internal_energy. scale: the factor
    of the pressure force over the variational one (1 / the gradient's lattice factor with
    kernel.normalise), which the elastic energy the forces conserve carries too."""
    rho0 = scene["fluid.rest_density"]
    c = scene["eos.sound_speed"]
    gamma = scene["eos.gamma"]
    scale = 1.0
    if scene["kernel.normalise"]:
        scale = 1.0 / gradient_lattice_factor(scene.dim, scene["fluid.spacing"], scene["fluid.h"],
                                               scene["kernel.density"], scene["kernel.gradient"])
    return dict(model=scene["eos.model"], rho0=rho0, k=scene["eos.k"] or c * c,
                B=rho0 * c * c / gamma, gamma=gamma, clamp=bool(scene["eos.clamp_negative"]),
                scale=scale)


def internal_energy(rho, mass: float, eos: dict) -> float:
    """Elastic energy stored by the equation of state [J (per m^(3-dim))].

    U = sum_i m e(rho_i), e(rho) = integral_{rho0}^{rho} p(r) / r^2 dr (the
    work done compressing a unit mass from rest density): for the linear EOS
    e = k (ln(rho/rho0) + rho0/rho - 1); for Tait e = B ((rho^(g-1)/rho0^g -
    1/rho0)/(g-1) + 1/rho - 1/rho0). With clamp_negative, p = 0 below rho0,
    so e = 0 there. Times eos["scale"] (eos_of), when given.
    """
    rho = np.asarray(rho, float)
    rho0 = eos["rho0"]
    if eos["clamp"]:
        rho = np.maximum(rho, rho0)
    rho = np.maximum(rho, 1e-12 * rho0)
    if eos["model"] == "linear":
        e = eos["k"] * (np.log(rho / rho0) + rho0 / rho - 1)
    else:
        gm = eos["gamma"]
        e = eos["B"] * ((rho ** (gm - 1) / rho0**gm - 1 / rho0) / (gm - 1) + 1 / rho - 1 / rho0)
    return float(mass * eos.get("scale", 1.0) * e.sum())


def energy(pos, vel, rho, mass: float, g, floor, eos: dict | None = None) -> dict:
    """Kinetic, potential and elastic energy [J in 3D, J/m in 2D].

    kinetic = sum m |v|^2 / 2; potential = -sum m g . (x - floor) with floor
    the domain's low corner (dim,), so it is >= 0 with gravity down; elastic =
    internal_energy(rho) (0 when eos is None); total = the sum.
    """
    pos, vel = np.asarray(pos, float), np.asarray(vel, float)
    g = np.asarray(g, float)
    ke = 0.5 * mass * float((vel**2).sum())
    pe = -mass * float(((pos - np.asarray(floor, float)) @ g).sum())
    ue = internal_energy(rho, mass, eos) if eos is not None else 0.0
    return dict(kinetic=ke, potential=pe, elastic=ue, total=ke + pe + ue)
