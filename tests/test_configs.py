"""Every shipped scene (configs/*.toml) validates and runs a few steps."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIGS, read_frames, status_of
from sphsim.physics import kernels
from sphsim.scene.loader import load_scene
from sphsim.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("one_thread")

SCENES = sorted(CONFIGS.glob("*.toml"))
STEPS = 3


def test_the_configs_folder_is_not_empty():
    names = {p.stem for p in SCENES}
    assert {"dambreak", "dambreak_paper", "tank2d", "tank3d", "streamfill"} <= names


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_shipped_scene_runs_a_few_steps(path, in_tmp, cli):
    sc = load_scene(path)
    res = cli("run", str(path), "--out", "out.h5", "--max-steps", str(STEPS), "--threads", "1")
    assert res.exit_code == 0, res.output
    assert "warning" not in res.stderr  # no fixed dt above its CFL limit
    st = status_of("out.h5")
    assert st["state"] == "interrupted" and st["step"] == STEPS
    frames = read_frames("out.h5")
    assert len(frames) >= 1 and frames[0]["step"] == 0
    # the state after the steps: finite, inside the domain, nothing flung out
    sim = Simulation(sc)
    n_blocks = sim.n
    sim.run(max_steps=STEPS)
    x, v = sim.field("position"), sim.field("velocity")
    lo, hi = np.asarray(sc["domain.lo"]), np.asarray(sc["domain.hi"])
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(v))
    assert np.all(x >= lo) and np.all(x <= hi)
    if sc.emitters:
        assert sim.n > n_blocks  # the stream has started
        assert np.all(np.linalg.norm(v, axis=1) <= 2 * max(e["speed"] for e in sc.emitters) + 1.0)
    else:
        assert sim.n == len(frames[0]["id"]) > 0
        # a few steps from rest: the released column's faces (hydrostatic inside, a free
        # surface outside) feel at most a pressure drop of rho g H over the kernel radius h,
        # so |v| <= g (1 + H / h) t, with some margin
        height = max(blk["hi"][1] - blk["lo"][1] for blk in sc.blocks)
        assert np.linalg.norm(v, axis=1).max() < 9.81 * sim.time * 2 * (1 + height / sim.h) + 1e-3


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_shipped_scene_starts_at_rest_density(path, cli):
    # on the plain lattice (a block resting on the floor starts hydrostatic by default:
    # tests/test_particles.py)
    sc = load_scene(path, [f"block.{i}.hydrostatic=false" for i in range(len(load_scene(path).blocks))])
    res = cli("check", str(path))
    assert res.exit_code == 0 and "ok: the scene is valid" in res.stdout, res.output
    s = Simulation(sc).summary()
    if not sc.blocks:  # a stream starts empty
        assert s["particles"] == 0 and s["capacity"] > 0
        return
    # particles inside the block (or against a mirror wall) see the whole lattice: the
    # density mass x the lattice sum, to the solver precision (float32: 1e-6); that is the
    # rest density for the normalised kernels, whose mass is chosen so, and for the paper's
    # scene, whose mass and rest density are as printed, 3.3 x it (docs/physics.md, 4.)
    lattice = sc["fluid.mass"] * kernels.lattice_sum(sc.dim, sc["fluid.spacing"], sc["fluid.h"],
                                                      sc["kernel.density"])
    assert s["density_ratio"][2] == pytest.approx(lattice / sc["fluid.rest_density"], rel=1e-5)
    if sc["kernel.density"] != "paper16":
        assert s["density_ratio"][2] == pytest.approx(1.0, abs=1e-5)
    assert s["particles"] == sum(
        int(np.prod([np.floor((b - a) / sc["fluid.spacing"] + 1e-9) for a, b in zip(blk["lo"], blk["hi"])]))
        for blk in sc.blocks)


def test_the_package_ships_every_scene_of_configs():
    # sphsim/scenes/ is what a pip install has (`sphsim bench --accuracy` reads the reference
    # problems from it); configs/ keeps the same files for the source tree and the README
    from sphsim.accuracy.metrics import REFERENCES, configs_dir
    from sphsim.scene.loader import builtin_scene_names, builtin_scenes_dir

    assert configs_dir() == builtin_scenes_dir()
    assert builtin_scenes_dir().parent.name == "sphsim"
    assert builtin_scene_names() == [p.stem for p in SCENES]
    for p in SCENES:
        assert (builtin_scenes_dir() / p.name).read_bytes() == p.read_bytes(), p.name
    assert set(REFERENCES) <= set(builtin_scene_names())


def test_a_shipped_scene_runs_by_name_from_any_folder(in_tmp, cli):
    res = cli("run", "tank2d", "--out", "t.h5", "--max-steps", "1", "-q")
    assert res.exit_code == 0, res.output
    assert status_of("t.h5")["step"] == 1
    (in_tmp / "tank2d").mkdir()  # a folder of that name in the working folder comes first
    res = cli("run", "tank2d", "-q")
    assert res.exit_code == 2 and "is a folder" in res.stderr
    res = cli("run", "no_such_scene", "-q")
    assert res.exit_code == 2 and "or the name of a shipped one: cube_dambreak, cube_dambreak_dfsph, dambreak," in res.stderr
