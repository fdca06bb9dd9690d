"""The scenes a newcomer writes first, with the defaults (docs/stability.md, "First scenes").

- A square (2D) or cube (3D) of water at rest in a large box, no gravity: it must stay at
  rest to round-off for 10 s. Its free-surface particles have 0.70-0.75 rho0 (their kernel
  is cut off); without eos.clamp_negative (the old default) that is a tension that tore
  the square apart (2.3 m/s by t = 0.15 s in 2D, 7.1 m/s by 0.1 s in 3D).
- A plain dam break in a closed box, 10 s of sloshing: the total energy (kinetic +
  potential + elastic) may never exceed its start by more than ENERGY_TOL. With the old
  pressure force, (p_i + p_j) / (rho_i rho_j), which is not the gradient of the elastic
  energy of summed densities, it grew 10-30x by t = 4 s in 2D (forces.pressure = "sum").
- A tank at rest under gravity: it starts hydrostatic (block.hydrostatic), and with
  time.settle it finds the particles' own equilibrium and then stays at rest.

Each scene is written as a newcomer would: geometry, spacing, duration; nothing else.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import toml_text
from sphsim.accuracy.metrics import energy, eos_of
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation

ENERGY_TOL = 0.03  # "a few percent": the dissipation may only lower the energy


def square(dim: int, gravity: bool, side=0.3, duration=10.0) -> dict:
    """A square/cube of water: floating in the middle of a 1 m box without gravity, or filling
    the bottom of a box `side` wide with it (a tank)."""
    s = 0.01 if dim == 2 else 0.03
    if gravity:
        hi = [side, 2 * side] + [side] * (dim - 2)
        block = {"lo": [0.0] * dim, "hi": [side] * dim}
    else:
        hi = [1.0] * dim
        block = {"lo": [0.5 - side / 2] * dim, "hi": [0.5 + side / 2] * dim}
    t = {"scene": {"dim": dim}, "domain": {"hi": hi}, "fluid": {"spacing": s},
         "time": {"duration": duration}, "block": [block]}
    if not gravity:
        t["gravity"] = {"g": [0.0] * dim}
        t["eos"] = {"sound_speed": 24.0}  # (no default without gravity and motion)
    return t


def run_watching(sim, every: float, settle: bool = True):
    """Run to the end; returns (times, max speed, max displacement from the start by id,
    total energy) sampled every `every` s of scene time."""
    sc = sim.scene
    if settle:
        sim.settle()
    sim.stepper.neighbour_pass()
    order = np.argsort(sim.field("id"))
    x0 = np.array(sim.field("position"), float)[order]
    eos = eos_of(sc)
    out = []
    nxt = 0.0

    def sample():
        o = np.argsort(sim.field("id"))
        x = np.asarray(sim.field("position"), float)[o]
        v = np.asarray(sim.field("velocity"), float)
        e = energy(x, v, sim.field("density"), sc["fluid.mass"], sc["gravity.g"], sc["domain.lo"],
                   eos)["total"]
        out.append((sim.time, float(np.sqrt((v * v).sum(1)).max()),
                    float(np.abs(x - x0).max()), e))

    sample()
    while sim.time < sc["time.duration"] * (1 - 1e-12):
        sim.advance()
        if sim.time >= nxt:
            sample()
            nxt += every
    sample()
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_a_square_of_water_at_rest_without_gravity_stays_at_rest_for_10_s(dim):
    sc = parse_scene(toml_text(square(dim, gravity=False)), f"rest{dim}d.toml")
    assert sc["eos.clamp_negative"] and sc["viscosity.model"] == "none"  # the defaults
    sim = Simulation(sc)
    rec = run_watching(sim, every=0.5)
    # round-off: the free-surface particles' pressure is clamped to 0 and the interior's
    # lattice sits exactly at rho0 (the mass is chosen so), so nothing drives a motion:
    # |v| stays at the rounding of the force sums (~1e-13 m/s), positions at ~1e-14 m
    assert rec[:, 1].max() < 1e-9, rec[:, 1].max()
    assert rec[:, 2].max() < 1e-9 * sc["fluid.spacing"] * 1e6, rec[:, 2].max()
    assert sim.time == pytest.approx(10.0)


def test_without_the_clamp_the_square_tears_apart():
    # the reason for the default: the old default (no clamp) on the same square
    t = square(2, gravity=False, duration=0.15)
    t["eos"]["clamp_negative"] = False
    t["watch"] = {"max_energy_growth": 0.0}
    sim = Simulation(parse_scene(toml_text(t), "tear.toml"))
    rec = run_watching(sim, every=0.05)
    assert rec[-1, 1] > 0.2  # m/s (with the clamp: 1e-13): the surface tension flings them apart


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_a_dam_break_sloshing_in_a_closed_box_never_gains_energy_over_10_s(dim):
    # a 0.25 m x 0.3 m column in a closed 1 m x 0.6 m box (3D: 0.24 m deep), mirror walls,
    # defaults otherwise: the surge runs up the far wall, breaks and sloshes for 10 s
    s = 0.01 if dim == 2 else 0.02
    t = {"scene": {"dim": dim}, "domain": {"hi": [1.0, 0.6] + [0.24] * (dim - 2)},
         "fluid": {"spacing": s}, "time": {"duration": 10.0},
         "block": [{"lo": [0.0] * dim, "hi": [0.25, 0.3] + [0.24] * (dim - 2)}]}
    sim = Simulation(parse_scene(toml_text(t), f"slosh{dim}d.toml"))
    rec = run_watching(sim, every=0.05, settle=False)
    e0 = rec[0, 3]
    growth = (rec[:, 3] - e0).max() / e0
    assert growth < ENERGY_TOL, growth
    assert rec[:, 1].max() > 1.0  # it did break and slosh (sqrt(2 g H) = 2.4 m/s)
    assert rec[-1, 3] < e0  # and lost energy to the artificial viscosity and wall bounces


def test_the_old_pressure_force_creates_energy_in_the_same_dam_break():
    # the measured cause: forces.pressure = "sum" on the 2D dam break, watch on: the energy
    # watch stops it once the energy has grown by watch.max_energy_growth (25 %)
    t = {"scene": {"dim": 2}, "domain": {"hi": [1.0, 0.6]}, "fluid": {"spacing": 0.01},
         "forces": {"pressure": "sum"}, "eos": {"clamp_negative": False},
         "viscosity": {"alpha": 0.0}, "time": {"duration": 4.0},
         "block": [{"lo": [0.0, 0.0], "hi": [0.25, 0.3]}]}
    sim = Simulation(parse_scene(toml_text(t), "sum.toml"))
    with pytest.raises(Exception, match="total energy"):
        sim.run()


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_a_tank_at_rest_under_gravity_settles_and_stays_at_rest(dim):
    t = square(dim, gravity=True, duration=2.0)
    t["time"]["settle"] = 0.5
    sc = parse_scene(toml_text(t), f"tank{dim}d.toml")
    sim = Simulation(sc)
    rec = run_watching(sim, every=0.25)
    assert sim.settle_steps > 0
    # after settling the tank is at rest to round-off, and stays there for the 2 s measured
    # here; its surface does not move
    assert rec[:, 1].max() < 1e-6, rec[:, 1]
    assert rec[:, 2].max() < 1e-8 * sc["fluid.spacing"] * 1e3, rec[:, 2]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known: a resting free surface under gravity has a weak "
                   "particle-scale instability (growth about 5/s with the default artificial "
                   "viscosity alpha = 0.1, 20/s without; docs/stability.md); it grows from "
                   "round-off to mm/s in about 5 s")
@pytest.mark.parametrize("dim", [2])
def test_a_tank_at_rest_under_gravity_stays_at_rest_for_10_s(dim):
    t = square(dim, gravity=True, duration=10.0)
    t["time"]["settle"] = 0.5
    sim = Simulation(parse_scene(toml_text(t), f"tank{dim}d.toml"))
    rec = run_watching(sim, every=0.5)
    assert rec[:, 1].max() < 1e-6, rec[:, 1]
