"""The initial particles (sphsim/scene/particles.py): lattice blocks, their hydrostatic
start, emitter nozzles and timing."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import small_scene, toml_text
from sphsim.physics.eos import EOS
from sphsim.scene.loader import parse_scene
from sphsim.scene.particles import (Emitter, block_positions, hydrostatic_start,
                                    initial_particles, nozzle_offsets)


def test_a_block_holds_its_volume_over_spacing_to_the_dim_particles_at_cell_centres():
    p = block_positions([0.0, 0.0, 0.0], [0.2, 0.1, 0.3], 0.05)
    assert p.shape == (3, 4 * 2 * 6)
    assert np.allclose(np.unique(p[0]), [0.025, 0.075, 0.125, 0.175])
    # jittered: inside the block, displaced by at most the jitter
    q = block_positions([0.0, 0.0, 0.0], [0.2, 0.1, 0.3], 0.05, jitter=0.1, seed=3)
    assert np.all(np.abs(q - p) <= 0.1 * 0.05 + 1e-12)
    assert np.all((q >= 0) & (q <= np.array([[0.2], [0.1], [0.3]])))


@pytest.mark.parametrize("model", ["tait", "linear"])
def test_a_resting_block_on_the_floor_starts_with_the_weight_above_on_each_layer(model):
    t = small_scene(2)
    t["eos"] = {"model": model, "sound_speed": 20.0}
    sc = parse_scene(toml_text(t), "hs.toml")
    b = sc.blocks[0]
    lat = block_positions(b["lo"], b["hi"], sc["fluid.spacing"])
    comp = hydrostatic_start(lat, b, sc)
    assert np.array_equal(comp[0], lat[0])  # only along gravity
    ys = np.unique(lat[1])
    zs = np.unique(comp[1])
    assert zs.size == ys.size and np.all(zs < ys) and zs[0] > 0
    # each layer's spacing is the lattice's over the hydrostatic density: the density of the
    # layer between two centres, from the spacing, has the pressure of the weight above it
    rho0, g, H = sc["fluid.rest_density"], 9.81, b["hi"][1] - b["lo"][1]
    rho = rho0 * np.diff(ys) / np.diff(zs)
    depth = H - 0.5 * (ys[1:] + ys[:-1])  # on the lattice, at the middle between them
    e = EOS[model]
    k = sc["eos.k"] or sc["eos.sound_speed"] ** 2
    consts = tuple(float(x) for x in e.constants(rho0, sc["eos.sound_speed"], k, sc["eos.gamma"]))
    p = np.array([e.pressure(float(r), consts) for r in rho])
    np.testing.assert_allclose(p, rho0 * g * depth, rtol=2e-3)


def test_only_a_resting_block_on_the_floor_is_compressed():
    t = small_scene(2)
    t["block"] = [{"lo": [0.0, 0.05], "hi": [0.2, 0.2]},                      # off the floor
                  {"lo": [0.25, 0.0], "hi": [0.35, 0.1], "velocity": [1.0, 0.0]},  # moving
                  {"lo": [0.0, 0.0], "hi": [0.2, 0.04], "hydrostatic": False}]   # switched off
    sc = parse_scene(toml_text(t), "hs.toml")
    pos, _ = initial_particles(sc)
    lattice = np.concatenate([block_positions(b["lo"], b["hi"], sc["fluid.spacing"])
                              for b in sc.blocks], axis=1)
    assert np.array_equal(pos, lattice)


def test_the_nozzle_lattice_lies_across_the_stream():
    off = nozzle_offsets([0.0, 0.0, 1.0], 0.1, 0.05)
    assert np.allclose(off[2], 0.0)  # perpendicular to the direction
    assert np.all(np.hypot(off[0], off[1]) <= 0.1 + 1e-12)
    assert off.shape[1] == 9 + 4  # the 5 x 5 lattice within the radius: 13 points


def test_an_emitter_emits_whole_layers_on_time_up_to_its_budget():
    spec = dict(position=[0.5, 0.5], direction=[1.0, 0.0], speed=2.0, radius=0.05, rate=0.0,
                start=0.1, stop=1.0, max_particles=50)
    e = Emitter(spec, 0.02)
    assert e.layer == 5 and e.interval == pytest.approx(0.02 / 2.0)
    assert e.due(0.05) == []  # before the start
    layers = e.due(0.1 + 2.5 * e.interval)
    assert len(layers) == 3  # at the start, one interval, two intervals
    pos, vel = layers[-1]
    assert np.allclose(vel, [[2.0], [0.0]])
    assert e.capacity(10.0) == 50
    e.due(10.0)
    assert e.emitted == 50  # never more than max_particles, in whole layers
