"""The run loop (sphsim/solver/simulation.py): the time step and its limits, settling,
emitters, and the scheme's declaration it steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import small_scene, toml_text
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation
from sphsim.solver.wcsph import WCSPH


def sim_of(**tables):
    t = small_scene(2)
    for k, v in tables.items():
        t.setdefault(k, {}).update(v)
    return Simulation(parse_scene(toml_text(t), "sim.toml"))


def test_the_time_step_limits_are_the_documented_cfl_limits():
    sim = sim_of(viscosity={"model": "morris", "nu": 1e-3})
    sc = sim.scene
    hh, cfl, c = 0.5 * sc["fluid.h"], sc["time.cfl"], sc["eos.sound_speed"]
    lim = sim.dt_limits(4.0, 9.0)  # |a| = 2 m/s^2, |v| = 3 m/s
    assert lim.sound == pytest.approx(cfl * hh / (c + 3.0))
    assert lim.force == pytest.approx(cfl * math.sqrt(hh / 2.0))
    assert lim.viscosity == pytest.approx(cfl * hh * hh / 1e-3)
    assert lim.smallest() == min(lim.sound, lim.force, lim.viscosity)
    # the quadratic artificial viscosity's signal speed counts in the sound limit
    sim = sim_of(viscosity={"model": "morris", "nu": 1e-3, "beta": 2.0})
    assert sim.dt_limits(4.0, 9.0).sound == pytest.approx(cfl * hh / (c + 3.0 * (1 + 2.4)))


def test_an_adaptive_step_lands_on_the_frame_times():
    sim = sim_of(output={"interval": 0.003})
    sim.run(max_steps=200)
    assert sim.frames >= 2
    # every frame's time is a multiple of the interval, to round-off
    assert abs(sim.next_frame / 0.003 - round(sim.next_frame / 0.003)) < 1e-9


def test_settling_damps_the_start_to_rest_and_then_the_clock_starts_at_zero():
    sim = sim_of(time={"settle": 0.05})
    steps = sim.settle()
    assert steps > 10 and sim.settle_steps == steps
    assert sim.time == 0.0 and sim.steps == 0
    s = sim.stepper
    assert np.all(s.vel[:, :s.n] == 0.0) and s.stale
    assert sim.settle() == 0  # once


def test_the_scheme_declares_the_units_the_step_times():
    sim = sim_of()
    sim.run(max_steps=3)
    assert tuple(sim.stepper.phase_time) == WCSPH().units(phased=False)
    assert all(v > 0 for v in sim.stepper.phase_time.values())
    phased = Simulation(sim.scene, phased=True)
    phased.run(max_steps=3)
    assert tuple(phased.stepper.phase_time) == tuple(p.name for p in WCSPH.phases)
    # every phase is in exactly one production pass
    groups = WCSPH().groups()
    assert set(groups) == {p.group for p in WCSPH.phases} and len(groups) == 4


def test_emitters_add_their_layers_with_new_ids():
    t = small_scene(2)
    t["emitter"] = [{"position": [0.3, 0.2], "direction": [0.0, -1.0], "speed": 1.0,
                     "radius": 0.03, "max_particles": 30}]
    sim = Simulation(parse_scene(toml_text(t), "emit.toml"))
    n0 = sim.n
    sim.run(max_steps=100)
    assert n0 < sim.n <= n0 + 30
    ids = sim.field("id")
    assert np.array_equal(np.sort(ids), np.arange(sim.n))
