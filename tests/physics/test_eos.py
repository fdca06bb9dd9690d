"""Equations of state (sphsim/physics/eos.py): each entry's jitted pressure, its elastic
energy and its hydrostatic compression, against their definitions."""

from __future__ import annotations

import numpy as np
import pytest

from sphsim.physics.eos import EOS

RHO0, C, GAMMA = 1000.0, 20.0, 7.0
K = C * C


def law(name):
    e = EOS[name]
    consts = tuple(float(x) for x in e.constants(RHO0, C, K, GAMMA))
    return e, (lambda rho: e.pressure(float(rho), consts))


@pytest.mark.parametrize("name", EOS.names())
def test_pressure_vanishes_at_rest_density_and_has_the_sound_speed(name):
    _, p = law(name)
    assert p(RHO0) == 0.0
    # dp/drho = c^2 at rest density (the sound speed the time step is built on)
    d = 1e-3
    assert (p(RHO0 + d) - p(RHO0 - d)) / (2 * d) == pytest.approx(C * C, rel=1e-6)


def test_the_laws_as_documented():
    _, lin = law("linear")
    _, tait = law("tait")
    assert lin(1010.0) == pytest.approx(K * 10.0, rel=1e-14)
    B = RHO0 * C * C / GAMMA
    assert tait(1010.0) == pytest.approx(B * (1.01**GAMMA - 1), rel=1e-14)


@pytest.mark.parametrize("name", EOS.names())
def test_specific_energy_is_the_work_of_compression(name):
    # e(rho) = integral_{rho0}^{rho} p(r) / r^2 dr, by the trapezoid rule on a fine grid
    e, p = law(name)
    for rho in (950.0, 1000.0, 1030.0):
        r = np.linspace(RHO0, rho, 20001)
        f = np.array([p(x) / (x * x) for x in r])
        work = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(r)))
        assert e.specific_energy(np.array(rho), RHO0, C, K, GAMMA) == pytest.approx(
            work, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("name", EOS.names())
def test_hydrostatic_depth_puts_the_weight_above_on_each_layer(name):
    # a layer that lay at depth d on the resting lattice lies at depth D(d), compressed to
    # rho(d) with p(rho(d)) = rho0 g d: dD/dd = rho0 / rho(d)
    e, p = law(name)
    g = 9.81
    d = np.linspace(0.0, 0.5, 501)
    D = e.hydrostatic_depth(d, g, RHO0, C, K, GAMMA)
    rho = RHO0 * np.gradient(d, D)  # rho0 dd/dD
    pres = np.array([p(x) for x in rho])
    np.testing.assert_allclose(pres[1:-1], RHO0 * g * d[1:-1], rtol=1e-4, atol=1e-3)
    assert D[0] == 0.0 and np.all(np.diff(D) > 0) and D[-1] < d[-1]
