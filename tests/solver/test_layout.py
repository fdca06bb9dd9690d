"""The compile-time choices and the parameter vector (sphsim/solver/layout.py)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import small_scene, toml_text
from sphsim.physics.eos import EOS
from sphsim.physics.kernels import GRADIENTS, KERNELS
from sphsim.physics.registry import Terms
from sphsim.scene.loader import parse_scene
from sphsim.solver import layout as L


def scene(**tables):
    t = small_scene(3)
    for k, v in tables.items():
        t.setdefault(k, {}).update(v)
    return parse_scene(toml_text(t), "layout.toml")


def test_the_choices_are_the_scenes_names_and_their_terms_literal_names_every_family():
    sc = scene(kernel={"density": "cubic", "gradient": "spiky_paper"}, eos={"model": "tait"})
    ch = L.choices_from_scene(sc)
    assert (ch.kernel, ch.gradient, ch.eos) == ("cubic", "spiky_paper", "tait")
    t = Terms.parse(ch.terms)
    assert t["kernel"] == "cubic" and t["gradient"] == "spiky_paper"
    assert t["viscous_gradient"] == "spiky"  # the paper's eq. 15 is not a gradient
    assert t["viscosity"] == "morris" and t["artificial"] == "monaghan"
    # "density": the kernel's own gradient, by its name
    ch = L.choices_from_scene(scene(kernel={"density": "wendland_c4", "gradient": "density"}))
    assert ch.gradient == "wendland_c4" and Terms.parse(ch.terms)["viscous_gradient"] == "wendland_c4"
    # no artificial viscosity: its term is "none" (compiled out)
    ch = L.choices_from_scene(scene(viscosity={"alpha": 0.0}))
    assert ch.artificial == "none"


def test_each_terms_block_holds_its_entrys_constants_in_the_solvers_precision():
    sc = scene(scene={"precision": "float32"}, kernel={"density": "cubic", "normalise": False})
    prm = L.param_vector(sc, np.float32)
    assert prm.dtype == np.float32 and prm.size == L.NPRM
    h, dim = sc["fluid.h"], sc.dim
    w = KERNELS["cubic"].w_constants(dim, h)
    assert np.array_equal(prm[L.KERNEL:L.KERNEL + len(w)], np.array(w, np.float32))
    g = GRADIENTS["cubic"].grad_constants(dim, h)
    assert np.array_equal(prm[L.GRADIENT:L.GRADIENT + len(g)], np.array(g, np.float32))
    e = EOS["tait"].constants(sc["fluid.rest_density"], sc["eos.sound_speed"], 0.0,
                              sc["eos.gamma"])
    assert np.array_equal(prm[L.EOS_AT:L.EOS_AT + len(e)], np.array(e, np.float32))
    assert prm[L.CW] == np.float32(KERNELS["cubic"].constant(dim, h))


def test_normalise_divides_only_the_gradients_scale():
    a = L.param_vector(scene(kernel={"normalise": False}), np.float64)
    b = L.param_vector(scene(kernel={"normalise": True}), np.float64)
    ga, gb = a[L.GRADIENT:L.GRADIENT + 3], b[L.GRADIENT:L.GRADIENT + 3]  # Wendland: ih, 1, C'
    assert np.array_equal(ga[:2], gb[:2]) and gb[2] > ga[2]
    assert gb[2] / ga[2] == pytest.approx(1 / 0.95, rel=0.02)  # 3D, h = 2 spacings


def test_a_block_holds_at_most_its_numbers():
    prm = np.zeros(L.NPRM)
    with pytest.raises(ValueError):
        L._fill(prm, L.KERNEL, range(L.BLOCK + 1))


def test_only_3d_half_pair_wendland_scenes_take_the_vector_density():
    assert L.vector_density(L.choices_from_scene(scene(kernel={"density": "wendland"})))
    assert not L.vector_density(L.choices_from_scene(scene(kernel={"density": "cubic"})))
    t = small_scene(3)
    t["domain"]["periodic"] = [True, False, False]
    t["domain"]["hi"] = [0.3, 0.3, 0.3]
    assert not L.vector_density(L.choices_from_scene(parse_scene(toml_text(t), "p.toml")))
