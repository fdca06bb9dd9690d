"""The update, walls and watch phases (sphsim/solver/integrator.py): each particle's
functions against their definitions, and the production pass against the phased passes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import small_scene, toml_text
from sphsim.scene.loader import parse_scene
from sphsim.solver import integrator as I
from sphsim.solver.simulation import Simulation


def test_symplectic_euler_moves_with_the_new_velocity():
    x, v = I.kick_drift.py_func(1.0, 2.0, -3.0, 0.1)
    assert v == pytest.approx(2.0 - 0.3) and x == pytest.approx(1.0 + 0.1 * 1.7)


def test_a_wall_puts_a_particle_back_inside_and_reflects_it_damped():
    x, v = I.wall.py_func(-0.01, -2.0, 0.0, 1.0, 0.5, 1e-3, False)
    assert x == 1e-3 and v == 1.0  # -rest v
    x, v = I.wall.py_func(1.2, 3.0, 0.0, 1.0, 0.5, 1e-3, False)
    assert x == 1.0 - 1e-3 and v == -1.5
    x, v = I.wall.py_func(0.5, 3.0, 0.0, 1.0, 0.5, 1e-3, False)
    assert (x, v) == (0.5, 3.0)  # inside: untouched


def test_a_periodic_axis_wraps():
    x, v = I.wall.py_func(1.25, 3.0, 0.0, 1.0, 0.5, 1e-3, True)
    assert x == pytest.approx(0.25) and v == 3.0
    x, _ = I.wall.py_func(-0.25, 3.0, 0.0, 1.0, 0.5, 1e-3, True)
    assert x == pytest.approx(0.75)


def test_the_displacement_box_holds_the_mirror_image_near_a_wall():
    # near a wall (within 2 cutoffs at the build) a displacement d adds [-|d|, |d|]
    d, lo, hi = I.displacement.py_func(0.12, 0.1, 0.0, 1.0, 0.25, False, True)
    assert d == pytest.approx(0.02) and lo == pytest.approx(-0.02) and hi == pytest.approx(0.02)
    d, lo, hi = I.displacement.py_func(0.52, 0.5, 0.0, 1.0, 0.25, False, True)
    assert lo == hi == pytest.approx(0.02)  # far from the walls: [d, d]
    d, lo, hi = I.displacement.py_func(0.02, 0.98, 0.0, 1.0, 0.25, True, False)
    assert d == pytest.approx(0.04)  # the minimum image across a periodic axis


def test_watch_codes():
    assert I.watch_code.py_func(True, 1.0, 1000.0, 4.0, 3000.0) == 0
    assert I.watch_code.py_func(False, 1.0, 1000.0, 4.0, 3000.0) == 1
    assert I.watch_code.py_func(True, 9.0, 1000.0, 4.0, 3000.0) == 2
    assert I.watch_code.py_func(True, 1.0, 4000.0, 4.0, 3000.0) == 3
    assert set(I.WATCH_CAUSES) == {1, 2, 3, I.UNCONVERGED}  # (4: set by a scheme, dfsph.update)


def test_the_phased_update_walls_and_watch_equal_the_fused_pass():
    # the same state advanced by the production pass and by the three phase passes: the same
    # positions, velocities, flags and staleness (the same functions of each particle)
    t = small_scene(2)
    t["block"][0]["velocity"] = [3.0, -2.0]  # into the walls: reflections happen
    out = []
    for phased in (False, True):
        sim = Simulation(parse_scene(toml_text(t), "upd.toml"), phased=phased)
        sim.run(max_steps=30)
        s = sim.stepper
        o = np.argsort(s.ids[:s.n])
        out.append((s.pos[:, :s.n].T[o], s.vel[:, :s.n].T[o], s.flags[:s.n][o]))
    for a, b in zip(*out):
        # (the phased force passes group their sums otherwise: round-off apart)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
