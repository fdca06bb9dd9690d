"""The DFSPH scheme (solver.scheme = 'dfsph', sphsim/solver/dfsph.py): its factors against
their definition, its run against WCSPH's machinery (threads, --resume, float32, the watch),
and a tank at rest against rho g H."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation
from tests.conftest import (assert_same_frames, read_frames, sphsim_command, status_of, toml_text,
                            write_scene)


def tank(dim: int = 2, **over) -> dict:
    """A small tank of water at rest (2D: 20 x 20 = 400 particles, 20 layers), DFSPH with a
    loose tolerance and short steps (what the scheme holds today: the report of issue 19)."""
    t = {
        "scene": {"name": "dfsph tank", "dim": dim, "precision": "float64"},
        "domain": {"hi": [0.2, 0.3] + ([0.1] if dim == 3 else [])},
        "fluid": {"rest_density": 1000.0, "spacing": 0.01},
        "viscosity": {"alpha": 0.0},
        "solver": {"scheme": "dfsph", "density_tolerance": 0.5},
        "time": {"duration": 0.06, "dt_max": 0.004},
        "output": {"interval": 0.02},
        "block": [{"lo": [0.0, 0.0] + ([0.0] if dim == 3 else []),
                   "hi": [0.2, 0.2] + ([0.1] if dim == 3 else [])}],
    }
    for k, v in over.items():
        table, key = k.split("__")
        t[table][key] = v
    return t


def sim_of(t: dict) -> Simulation:
    return Simulation(parse_scene(toml_text(t), "dfsph.toml"))


def test_the_factor_is_the_inverse_of_the_pressure_systems_diagonal():
    # alpha_i = 1 / (|sum_j m grad W_ij|^2 + sum_j |m grad W_ij|^2): a pressure q = 1 at one
    # interior particle, applied by the pressure-force pass and a kick of dt = 1, changes its
    # density rate by exactly -1 / alpha_i (the Jacobi diagonal the solve divides by)
    sim = sim_of(tank(2))
    s, n = sim.stepper, sim.stepper.n
    s.prepare()
    s.build_lists()
    s.passes["density"](s.particles, s.lists, n, s.prm)
    z = s.dtype.type(0)
    s.passes["factor"](s.particles, s.lists, n, s.prm, z, z, s.W, s.alpha, s.warm, s.sums)
    i0 = int(np.argmin((s.pos[0, :n] - 0.1) ** 2 + (s.pos[1, :n] - 0.1) ** 2))
    pk = s.particles.packed
    pk[:n, 4] = 0.0  # (2D: the pressure-term slot)
    pk[i0, 4] = 1.0
    s.passes["pressure_force"](s.particles, s.lists, n, s.prm, s.tmax)
    s.vel[:, :n] = 0.0
    pk[:n, 2:4] = 0.0
    s.passes["kick"](s.particles, n, s.dtype.type(1.0))
    s.warm[:] = 0.0
    one = s.dtype.type(1.0)
    s.passes["divergence"](s.particles, s.lists, n, s.prm, one, one, s.W, s.alpha, s.warm, s.sums)
    assert s.alpha[i0] > 0
    assert s.W[i0, 0] * s.alpha[i0] == pytest.approx(-1.0, rel=1e-9)


def test_a_resting_block_starts_at_its_hydrostatic_pressure_uncompressed():
    # incompressible: the lattice is not compressed (WCSPH's hydrostatic start compresses it),
    # and the solve starts from p = rho0 g depth
    sim = sim_of(tank(2))
    s, n = sim.stepper, sim.stepper.n
    y = s.pos[1, :n]
    assert np.allclose(np.unique(np.round(y, 9)), 0.005 + 0.01 * np.arange(20))
    p = s.warm[0, :n] * 1000.0 ** 2
    assert np.allclose(p, 1000.0 * 9.81 * (0.2 - y))


def test_a_pressure_form_other_than_variational_is_refused():
    from sphsim.errors import SceneError

    t = tank(2)
    t["forces"] = {"pressure": "sum"}
    with pytest.raises(SceneError, match="variational"):
        sim_of(t)


def test_a_solve_that_does_not_converge_stops_the_run_with_exit_3(tmp_path):
    scene = write_scene(tmp_path / "s.toml", tank(2, solver__max_iterations=1,
                                                   solver__density_tolerance=1e-4))
    out = tmp_path / "s.h5"
    proc = subprocess.run(sphsim_command() + ["run", str(scene), "--out", str(out), "-q"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 3, proc.stderr
    err = proc.stderr
    assert "constant-density solve did not converge in 1 iterations" in err
    assert "at step 1 " in err and "particle ids [" in err and "Traceback" not in err
    assert status_of(out)["state"] == "unstable"
    assert len(read_frames(out)) == 2  # frame 0 and the failed state are kept


@pytest.mark.parametrize("dim", [2, 3])
def test_one_and_two_threads_give_identical_output(dim, tmp_path):
    scene = write_scene(tmp_path / "s.toml", tank(dim))
    out = {}
    for threads in (1, 2):
        path = tmp_path / f"t{threads}.h5"
        proc = subprocess.run(sphsim_command() + ["run", str(scene), "--out", str(path),
                                                  "--threads", str(threads), "-q"],
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        out[threads] = read_frames(path)
    assert len(out[1]) == 4
    assert_same_frames(out[2], out[1])


def test_resume_continues_bit_for_bit(tmp_path):
    # the solves' warm start (their summed pressures) is in the checkpoint: a run stopped
    # after its second frame and resumed writes the frames of the uninterrupted run
    scene = write_scene(tmp_path / "s.toml", tank(2))
    ref = tmp_path / "ref.h5"
    part = tmp_path / "part.h5"
    run = sphsim_command() + ["run", str(scene), "--threads", "1", "-q"]
    assert subprocess.run(run + ["--out", str(ref)], capture_output=True, timeout=600).returncode == 0
    proc = subprocess.run(run + ["--out", str(part), "--max-steps", "7"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert len(read_frames(part)) < len(read_frames(ref))
    proc = subprocess.run(sphsim_command() + ["run", str(scene), "--resume", str(part), "-q"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert_same_frames(read_frames(part), read_frames(ref))


def test_float32_runs_and_keeps_its_precision():
    t = tank(2)
    t["scene"]["precision"] = "float32"
    sim = sim_of(t)
    sim.run()
    assert sim.stepper.pos.dtype == np.float32 and sim.stepper.warm.dtype == np.float32
    assert sim.time == pytest.approx(0.06)
    assert np.isfinite(sim.stepper.pos[:, :sim.n]).all()


@pytest.mark.xfail(strict=True, reason="a resting tank does not hold still under DFSPH yet: its "
                   "density solve stops converging within 0.2 s (docs/dfsph.md, measured)")
def test_a_tank_at_rest_stays_at_rest_with_the_hydrostatic_pressure():
    # 0.5 s at rest: the solve holds the density within its tolerance, the velocities stay
    # below 1 % of sqrt(g H) (a fluid at rest), and the bottom layer's pressure is rho g H
    # within 5 % (the bottom particles sit half a spacing above the floor: rho g (H - s/2)
    # is 2.5 % below rho g H at 20 layers)
    t = tank(2, time__duration=0.5, solver__density_tolerance=0.05)
    sim = sim_of(t)
    sim.run()
    s, n = sim.stepper, sim.n
    assert sim.stepper.solver["density_error"] <= 5e-4
    assert np.abs(s.vel[:, :n]).max() < 0.01 * np.sqrt(9.81 * 0.2)
    bottom = s.pos[1, :n] < 0.01
    assert s.prs[:n][bottom].mean() == pytest.approx(1000 * 9.81 * 0.2, rel=0.05)


def test_each_frame_stores_the_solves_iterations_and_errors(tmp_path):
    # /frames/iterations etc. (docs/output-format.md): frame k's means over the steps since
    # frame k - 1; a WCSPH file has none and reads as before
    import sphsim

    t = tank(2)
    out = tmp_path / "d.h5"
    sphsim.run(parse_scene(toml_text(t), "d.toml"), str(out), overwrite=True)
    with sphsim.open_run(str(out)) as run:
        sv = run.solver
        assert set(sv) == {"iterations", "divergence_iterations", "density_error",
                           "divergence_error"}
        assert len(sv["iterations"]) == run.n_frames == 4
        assert (sv["iterations"][1:] >= 2).all()  # solver.min_iterations
        assert (sv["density_error"][1:] <= 5e-3).all()  # the tolerance, 0.5 %
        assert (sv["density_error"][1:] > 0).all()
    t["solver"] = {"scheme": "wcsph"}
    out2 = tmp_path / "w.h5"
    sphsim.run(parse_scene(toml_text(t), "w.toml"), str(out2), overwrite=True)
    with sphsim.open_run(str(out2)) as run:
        assert run.solver == {} and run.n_frames == 4


def test_bench_refuses_a_dfsph_scene_rather_than_print_wcsphs_breakdown(tmp_path, cli):
    scene = write_scene(tmp_path / "s.toml", tank(2))
    res = cli("bench", "--scene", str(scene), "--particles", "400", "--repeat", "1")
    assert res.exit_code == 2
    assert "solver.scheme = 'dfsph' has no breakdown here yet" in res.output
    assert "Traceback" not in res.output


def test_periodic_axes_obstacles_and_emitters_run_under_dfsph():
    # a 2D channel periodic along x, an obstacle box above the water, a stream poured on it: the
    # same lists, update pass and emitters as WCSPH's; after 0.06 s the emitter has added
    # particles, none sits inside the obstacle, and every value is finite
    t = tank(2)
    t["domain"]["periodic"] = [True, False]
    t["obstacle"] = [{"lo": [0.08, 0.15], "hi": [0.12, 0.2]}]
    t["block"] = [{"lo": [0.0, 0.0], "hi": [0.2, 0.1]}]
    t["emitter"] = [{"position": [0.1, 0.25], "direction": [0.0, -1.0], "speed": 1.0,
                     "radius": 0.02, "max_particles": 200}]
    sim = sim_of(t)
    n0 = sim.n
    sim.run()
    s, n = sim.stepper, sim.n
    assert n > n0
    assert np.isfinite(s.pos[:, :n]).all() and np.isfinite(s.vel[:, :n]).all()
    x, y = s.pos[0, :n], s.pos[1, :n]
    assert not np.any((x > 0.08) & (x < 0.12) & (y > 0.15) & (y < 0.2))
    assert (x >= 0).all() and (x < 0.2).all()  # wrapped on the periodic axis
