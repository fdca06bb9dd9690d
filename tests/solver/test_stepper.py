"""The step's kept neighbour lists (Verlet skin, kernel.skin).

Between builds the density pass sums over the kept list and reorders each row
so that the entries now closer than h come first; the force pass reads only
those. That is exact as long as no particle has moved half the skin since the
build: these tests move particles by less than that (the lists must still
equal brute force at the new positions), by more (the step must rebuild), and
compare whole runs with and without a skin.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import small_scene, toml_text
from sphsim.solver import layout as L
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation
from test_grid import brute_force, stepper_with

pytestmark = pytest.mark.usefixtures("one_thread")


def lists_equal_brute_force(sim, mirror):
    s, sc = sim.stepper, sim.scene
    n = s.n
    pos = s.pos[:, :n].T.astype(float)
    sure, maybe, wsum = brute_force(pos, sc["fluid.h"], sc["domain.lo"], sc["domain.hi"],
                                    sc["domain.periodic"], mirror, sc["kernel.density"])
    for i in range(n):
        got = {(int(e & L.JMASK), int(e >> L.JBITS)) for e in s.neighbours(i)}
        assert len(got) == len(s.neighbours(i)), f"particle {i}: duplicate entries"
        assert s.lists.near[i] <= s.lists.real[i] <= s.lists.length[i] and s.lists.real[i] + s.lists.near_ghosts[i] <= s.lists.length[i]
        found = got - {(i, 0)}
        assert sure[i] - {(i, 0)} <= found <= maybe[i], (
            f"particle {i}: missing {sorted(sure[i] - {(i, 0)} - found)}, "
            f"extra {sorted(found - maybe[i])}")
        assert s.rho[i] == pytest.approx(sc["fluid.mass"] * wsum[i], rel=1e-12)


@pytest.mark.parametrize("walls", ["reflect", "mirror"])
@pytest.mark.parametrize("seed", range(4))
def test_kept_lists_stay_exact_while_particles_move_less_than_half_the_skin(walls, seed):
    rng = np.random.default_rng(seed)
    h, skin = 0.1, 0.3
    pts = rng.uniform(0.0, 1.0, (300, 3))
    sim = stepper_with(pts, h, [0, 0, 0], [1, 1, 1], walls=walls)
    s = sim.stepper
    s.prm[L.HC], s.prm[L.HC2], s.prm[L.SKIN2] = h * (1 + skin), (h * (1 + skin)) ** 2, (skin * h / 2) ** 2
    s.cell_min = h * (1 + skin) / L.REACH
    s.neighbour_pass()
    assert s.lists.length[: s.n].sum() > (s.lists.near + s.lists.near_ghosts)[: s.n].sum()  # the skin shell holds entries
    ref = s.pos[:, : s.n].copy()
    for _ in range(3):  # random moves, each to within 0.49 skin h of the build
        d = rng.normal(size=(3, s.n))
        d *= rng.uniform(0, 0.49 * skin * h, s.n) / np.linalg.norm(d, axis=0)
        s.pos[:, : s.n] = np.clip(ref + d, 1e-9, 1 - 1e-9)
        s.moved()  # (the list density reads the positions' copy in the packed rows)
        s.run_unit("density")  # the kept lists, reordered
        lists_equal_brute_force(sim, mirror=walls == "mirror")


def small_sim(skin, dim=2, **over):
    t = small_scene(dim)
    t["scene"]["precision"] = "float64"
    t.setdefault("kernel", {})["skin"] = skin
    for k, v in over.items():
        table, key = k.split("__")
        t.setdefault(table, {})[key] = v
    return Simulation(parse_scene(toml_text(t), "skin.toml"))


def moved(s, d, dt=1e-3):
    """Stepper.update moving every particle by d (dim, n) from where it is; returns stale."""
    s.stale = False
    s.acc[:, : s.n] = 0.0
    s.vel[:, : s.n] = d / dt
    s.run_unit("update", dt)
    return s.stale


def skin_stepper(points, walls="mirror", h=0.1, skin=0.3, hi=(1, 1, 1)):
    sim = stepper_with(points, h, [0, 0, 0], list(hi), walls=walls)
    s = sim.stepper
    s.prm[L.HC], s.prm[L.HC2], s.prm[L.SKIN2] = h * (1 + skin), (h * (1 + skin)) ** 2, (skin * h / 2) ** 2
    s.cell_min = h * (1 + skin) / L.REACH
    s.neighbour_pass()
    return sim, s


def test_the_list_is_kept_exactly_while_one_of_the_two_bounds_holds():
    h, skin = 0.1, 0.3
    sk = skin * h
    rng = np.random.default_rng(0)
    middle = rng.uniform(0.4, 0.6, (40, 3))  # farther than 2 list cutoffs (0.26) from every wall
    sim, s = skin_stepper(middle)
    one = np.zeros((3, s.n))
    one[0, 7] = 0.45 * sk
    assert not moved(s, one)  # less than half the skin: both bounds hold
    one[0, 7] = 0.1 * sk
    assert not moved(s, one)  # 0.55 skin in all, alone: the box of displacements is 0.55 skin wide
    two = np.zeros((3, s.n))
    two[0, 3] = -0.56 * sk  # the two now approach each other by 1.11 skin: both bounds fail
    assert moved(s, two)
    s.neighbour_pass()
    together = np.zeros((3, s.n))
    together[1] = 2.0 * sk  # the whole fluid moves 2 skins: no pair moves relative to another
    assert not moved(s, together)
    s.run_unit("density")
    lists_equal_brute_force(sim, mirror=True)
    # near a wall (within 2 cutoffs of it) a displacement normal to the wall counts mirrored:
    # the particle's ghost approaches its neighbours by twice as much
    sim, s = skin_stepper(np.vstack([middle, [[0.5, 0.05, 0.5]]]))
    k = int(np.flatnonzero(s.ids[: s.n] == 40)[0])
    one = np.zeros((3, s.n))
    one[0, k] = 0.55 * sk  # along the wall: kept
    assert not moved(s, one)
    one[0, k] = 0.0
    one[1, k] = -0.55 * sk  # 0.55 toward the floor, its ghost 0.55 up: 1.1 skin, rebuilt
    assert moved(s, one)


@pytest.mark.parametrize("seed", range(4))
def test_kept_lists_stay_exact_under_the_box_bound(seed):
    """Random common motions plus jitter; whenever the step keeps the list, it must
    equal a fresh search (with mirror ghosts: the particles touch the walls along y
    and z), and some kept lists must have had a particle move past half the skin
    (the box bound at work: the common motion is mostly along x, where the
    particles stay 2 cutoffs from the walls)."""
    rng = np.random.default_rng(seed)
    h, skin = 0.1, 0.3
    sk = skin * h
    pts = rng.uniform(0.0, 1.0, (600, 3)) * [2.0, 1.0, 1.0] + [0.5, 0.0, 0.0]
    sim, s = skin_stepper(pts, hi=(3, 1, 1))
    kept_past_half = 0
    for _ in range(12):
        s.neighbour_pass()
        ref = s.pos[:, : s.n].copy()
        d = (rng.normal(size=(3, 1)) * [[1.0], [0.1], [0.1]]) * rng.uniform(0, 1.5 * sk)
        d = d + rng.normal(size=(3, s.n)) * rng.uniform(0, 0.2 * sk)
        d = np.clip(ref + d, 1e-3, [[3 - 1e-3], [1 - 1e-3], [1 - 1e-3]]) - ref  # clear of the clamp
        if not moved(s, d):
            assert np.allclose(s.pos[:, : s.n], ref + d, atol=1e-12)
            s.run_unit("density")
            lists_equal_brute_force(sim, mirror=True)
            kept_past_half += np.linalg.norm(d, axis=0).max() > 0.5 * sk
    assert kept_past_half > 0


def test_writing_a_frame_or_setting_the_state_forces_a_rebuild():
    sim = small_sim(0.15)
    sim.run(max_steps=1)
    s = sim.stepper
    s.stale = False
    sim._frame(None)
    assert s.stale  # the next step rebuilds, as a --resume from this frame will
    s.stale = False
    sim.set_state(sim.get_state())
    assert s.stale


@pytest.mark.parametrize("dim", [2, 3])
def test_a_run_with_a_skin_equals_the_run_without_to_round_off(dim):
    # the kept lists hold exactly the pairs a fresh search finds; only the order of the
    # sums differs (float64 round-off, amplified by a few hundred steps of a splash)
    runs = {}
    for skin in (0.0, 0.3):
        sim = small_sim(skin, dim, time__duration=0.05 if dim == 2 else 0.02)
        sim.run()
        order = np.argsort(sim.field("id"))
        runs[skin] = (sim.field("position")[order], sim.steps, sim.stepper.builds)
    (p0, n0, b0), (p1, n1, b1) = runs[0.0], runs[0.3]
    assert n0 == n1 and n0 > 20
    assert b1 < 0.6 * b0  # the skin saved builds (skin 0 rebuilds on every step that moved)
    scale = small_scene(dim)["fluid"]["spacing"]
    assert np.abs(p1 - p0).max() < 1e-8 * scale


def test_a_particle_crossing_the_middle_of_a_narrow_domain_keeps_its_wall(monkeypatch):
    # in a domain narrower than 2 h a particle near the middle lists ghosts
    # across the wall nearer at the build; when it moves past the middle before the next
    # build, the passes must keep mirroring across that wall (the one its entries were
    # searched for), not switch to the other one
    import test_grid

    rng = np.random.default_rng(7)
    h, skin = 0.1, 0.3
    pts = np.column_stack([rng.uniform(0, 0.15, 120), rng.uniform(0, 1, 120), rng.uniform(0, 1, 120)])
    pts[0] = [0.0745, 0.5, 0.5]  # 0.0005 left of the middle, within h of both walls
    pts[1] = [0.01, 0.5, 0.5]  # its ghost across the low wall is 0.085 from particle 0
    pts[2] = [0.14, 0.51, 0.5]  # and this one's across the high wall
    sim = stepper_with(pts, h, [0, 0, 0], [0.15, 1, 1], walls="mirror")
    s = sim.stepper
    s.prm[L.HC], s.prm[L.HC2], s.prm[L.SKIN2] = h * (1 + skin), (h * (1 + skin)) ** 2, (skin * h / 2) ** 2
    s.cell_min = h * (1 + skin) / L.REACH
    s.neighbour_pass()
    k = int(np.flatnonzero(s.ids[: s.n] == 0)[0])
    s.pos[0, k] += 0.001  # now 0.0005 right of the middle, far less than half the skin
    s.moved()
    s.run_unit("density")
    assert any(e >> L.JBITS & 1 for e in s.neighbours(k))  # it does have x-ghosts
    ref = {tuple(np.round(s.pos[:, i], 12)): s.lists.at_build[:, i].astype(float) for i in range(s.n)}
    original = test_grid.nearest_walls
    monkeypatch.setattr(test_grid, "nearest_walls", lambda x, *a: original(
        ref[tuple(np.round(np.asarray(x), 12))], *a))
    lists_equal_brute_force(sim, mirror=True)
