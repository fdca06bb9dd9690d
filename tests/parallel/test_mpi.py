"""One run on several MPI ranks (sphsim/parallel/) against the serial run: the same
particles after 500 steps on 2 and 3 ranks, mass and momentum conserved, the dam break's
front crossing the ranks' cuts (migration and halos), a killed rank, --resume on another
rank count. Each case runs mpiexec (MPICH's, from the `mpi` extra) on this machine."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import sphsim

HERE = Path(__file__).parent
JOB = HERE / "mpi_job.py"
DAM = HERE / "dambreak_2d.toml"
COLLISION = HERE / "collision_2d.toml"
FEATURES = HERE / "features_2d.toml"
ROOT = Path(sphsim.__file__).parent.parent  # this sphsim, for the ranks' imports
# float64 runs on ranks and serially part by round-off only: 1e-15-2e-14 m measured after
# 500 steps; this bound (relative to the domain) leaves four orders of magnitude for its
# growth and is still five below what a stale halo value does (1e-6 m and more)
ROUND_OFF = 1e-10


def _mpiexec():
    here = Path(sys.executable).parent / "mpiexec"
    return str(here) if here.exists() else shutil.which("mpiexec")


MPIEXEC = _mpiexec()
try:
    import mpi4py  # noqa: F401

    MISSING = None if MPIEXEC else "no mpiexec on PATH (pip install 'sphsim[mpi]')"
except ImportError:
    MISSING = "mpi4py is not installed (pip install 'sphsim[mpi]')"

pytestmark = pytest.mark.skipif(MISSING is not None, reason=str(MISSING))


def _env():
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_NUM_THREADS="1")
    for name in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_SIZE"):
        env.pop(name, None)  # (pytest itself under mpiexec: the serial run stays serial)
    return env


def _run(ranks: int, *args, timeout=300, check=True):
    cmd = ([MPIEXEC, "-n", str(ranks)] if ranks > 1 else []) + [sys.executable, *map(str, args)]
    p = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=timeout)
    if check:
        assert p.returncode == 0, p.stderr[-3000:]
    return p


def _job(tmp_path, scene, ranks, steps=500, *overrides):
    out = tmp_path / f"{scene.stem}_{ranks}.npz"
    _run(ranks, JOB, scene, steps, out, *overrides)
    return dict(np.load(out))


@pytest.fixture(scope="module")
def dam(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dam")
    return {r: _job(tmp, DAM, r) for r in (1, 2, 3)}


@pytest.mark.parametrize("ranks", [2, 3])
def test_same_particles_as_serial_after_500_steps(dam, ranks):
    serial, par = dam[1], dam[ranks]
    assert par["ids"].size == serial["ids"].size == 625
    np.testing.assert_array_equal(par["ids"], serial["ids"])
    assert par["time"] == pytest.approx(serial["time"], rel=1e-12)  # the same time steps
    size = 4.0  # m: the domain's longest side
    assert np.abs(par["pos"] - serial["pos"]).max() < 1e-5 * size  # the bound
    # float64: the sums differ from the serial run's only in their order, so the runs part by
    # round-off (measured 2e-14 m); a halo value one step stale parts them by 1e-6 m or more
    assert np.abs(par["pos"] - serial["pos"]).max() < ROUND_OFF * size
    assert np.abs(par["vel"] - serial["vel"]).max() < 1e-5 * np.abs(serial["vel"]).max()


@pytest.mark.parametrize("ranks", [2, 3])
def test_the_front_crosses_the_cuts(dam, ranks):
    """The column collapses along x: the slabs rebalance and particles change ranks; every
    rank keeps a share of them (balanced by count)."""
    par = dam[ranks]
    moved = np.count_nonzero(par["rank"] != par["first_rank"])
    assert moved > 10
    counts = np.bincount(par["rank"], minlength=ranks)
    assert counts.min() >= 0.8 * 625 / ranks
    assert par["builds"] >= 5  # lists rebuilt (and particles migrated) along the way


@pytest.fixture(scope="module")
def collision(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("collision")
    return {r: _job(tmp, COLLISION, r) for r in (1, 3)}


@pytest.mark.parametrize("ranks", [1, 3])
def test_mass_and_momentum_conserved(collision, ranks):
    """Only pair forces act (no gravity, the blocks far from the walls), so the total
    momentum stays its start, m (625 x (2, 0) + 225 x (-2, 0.5)) m/s, to round-off: a halo
    missing a neighbour, or holding a stale one, breaks a pair's action and reaction."""
    r = collision[ranks]
    assert r["ids"].size == 625 + 225  # mass: every particle (of one mass) still there
    np.testing.assert_array_equal(r["ids"], np.arange(850))
    p = r["vel"].sum(axis=1)  # per unit mass
    np.testing.assert_allclose(p, [800.0, 112.5], rtol=0, atol=1e-9 * 850 * 2.0)
    assert np.count_nonzero(r["rank"] != r["first_rank"]) > 0 or ranks == 1
    if ranks > 1:
        assert np.abs(r["pos"] - collision[1]["pos"]).max() < 1e-5 * 6.0


def test_a_rank_that_outgrows_its_arrays_reallocates_them(tmp_path, collision):
    """No room over the first slab and halo (domain.ROOM = 1): as the blocks meet, a rank's
    particles and halo outgrow its arrays, which are reallocated at the build; the run
    stays the serial one."""
    r = _job(tmp_path, COLLISION, 3, 500, "room=1.0")
    assert r["grows"] > 0
    np.testing.assert_array_equal(r["ids"], collision[1]["ids"])
    assert np.abs(r["pos"] - collision[1]["pos"]).max() < 1e-5 * 6.0
    np.testing.assert_allclose(r["vel"].sum(axis=1), [800.0, 112.5], rtol=0, atol=1e-9 * 850 * 2.0)


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_3d_with_the_vector_blocks(tmp_path, precision):
    """3D, Wendland: the density and force passes' eight-at-a-time blocks, which read the
    packed rows' positions (the halo's refresh writes them). float32 round-off grows over
    the 500 steps (measured 9e-7 m); the bound is the same 1e-5 of the domain."""
    scene = HERE / "dambreak_3d.toml"
    p = f'scene.precision="{precision}"'
    serial, par = (_job(tmp_path, scene, r, 500, p) for r in (1, 2))
    np.testing.assert_array_equal(par["ids"], serial["ids"])
    assert np.count_nonzero(par["rank"] != par["first_rank"]) > 0
    assert np.abs(par["pos"] - serial["pos"]).max() < 1e-5 * 2.0
    if precision == "float64":  # (measured 1.4e-15 m; 1.5e-6 without the packed positions)
        assert np.abs(par["pos"] - serial["pos"]).max() < ROUND_OFF * 2.0


def test_reflecting_walls_periodic_axis_obstacle_and_settling(tmp_path):
    # (the energy watch off: this coarse scene with reflecting walls gains energy, on ranks
    # as serially, at step 401)
    serial, par = (_job(tmp_path, FEATURES, r, 500, "watch.max_energy_growth=0") for r in (1, 3))
    np.testing.assert_array_equal(par["ids"], serial["ids"])
    assert par["time"] == pytest.approx(serial["time"], rel=1e-12)
    assert np.abs(par["pos"] - serial["pos"]).max() < 1e-5 * 4.0


def test_a_blow_up_on_ranks_stops_all_with_the_serial_message(tmp_path):
    """dt 20 x its sound limit: the watch fires at the same step as serially, names the
    same count and speed, says so once, and the file keeps the failing state."""
    outs, errs = {}, {}
    for r in (1, 2):
        outs[r] = tmp_path / f"blow_{r}.h5"
        p = _run(r, "-m", "sphsim", "run", DAM, "-o", outs[r], "--quiet", "--set", "time.dt=0.004",
                 "--set", "output.interval=0.004", check=False)
        assert p.returncode == 3, p.stderr
        errs[r] = p.stderr
    assert errs[2].count("sphsim: UNSTABLE:") == 1 and "Traceback" not in errs[2]
    msgs = []
    for r in (1, 2):
        with sphsim.open_run(outs[r]) as run:
            assert run.status_state == "unstable"
            msgs.append(run.status["message"])
            assert run.n_frames == 6  # frames 0-4 and the failing state
    head = [m.split("particle ids")[0] for m in msgs]
    assert head[0] == head[1]  # step, time, cause, count, limits, max speed
    assert "step 5" in head[0] and "speed above the limit" in head[0]


def test_ctrl_c_stops_every_rank_and_the_run_resumes(tmp_path):
    out = tmp_path / "int.h5"
    cmd = [MPIEXEC, "-n", "2", sys.executable, "-m", "sphsim", "run", str(DAM), "-o", str(out),
           "--quiet", "--set", "time.duration=5"]
    p = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    try:
        deadline = time.time() + 240
        while time.time() < deadline and p.poll() is None:
            time.sleep(0.5)
            try:
                with sphsim.open_run(out) as run:
                    if run.n_frames >= 3:
                        break
            except Exception:  # noqa: BLE001 - not there yet
                pass
        p.send_signal(signal.SIGINT)
        err = p.communicate(timeout=120)[1]
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert err.count("sphsim: interrupted at t =") == 1
    with sphsim.open_run(out) as run:
        assert run.status_state == "interrupted"
        k, t = run.n_frames, float(run.times[-1])
    _run(2, "-m", "sphsim", "run", DAM, "--resume", out, "--quiet", "--set",
         f"time.duration={t + 0.1:.6g}")
    with sphsim.open_run(out) as run:
        assert run.status_state == "complete" and run.n_frames == k + 2


def _rank_pid(launcher: int, rank: int) -> int | None:
    import psutil

    for child in psutil.Process(launcher).children(recursive=True):
        try:
            env, cmd = child.environ(), " ".join(child.cmdline())
            if env.get("PMI_RANK") == str(rank) and "sphsim" in cmd:
                return child.pid
        except psutil.Error:
            continue
    return None


def test_a_killed_rank_leaves_a_readable_file_that_resumes(tmp_path):
    out = tmp_path / "killed.h5"
    cmd = [MPIEXEC, "-n", "2", sys.executable, "-m", "sphsim", "run", str(DAM), "-o", str(out),
           "--quiet", "--set", "time.duration=5", "--set", "output.interval=0.01"]
    p = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 240
        frames = 0
        while frames < 4 and time.time() < deadline and p.poll() is None:
            time.sleep(0.5)
            try:
                with sphsim.open_run(out) as run:
                    frames = run.n_frames
            except Exception:  # noqa: BLE001 - not there yet, or caught mid-write
                frames = 0
        assert frames >= 4, "the run wrote no frames"
        pid = _rank_pid(p.pid, 1)
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode != 0
    with sphsim.open_run(out) as run:
        k = run.n_frames
        assert k >= 4
        for f in range(k):
            fr = run.frame(f, ("position", "id"))
            assert fr["position"].shape == (625, 2) and np.isfinite(fr["position"]).all()
            np.testing.assert_array_equal(fr["id"], np.arange(625))
        t_last = float(run.times[k - 1])
    # it continues, on another rank count, past the frames it had
    r = _run(3, "-m", "sphsim", "run", DAM, "--resume", out, "--quiet", "--set",
             f"time.duration={t_last + 0.03:.6g}", "--set", "output.interval=0.01")
    with sphsim.open_run(out) as run:
        assert run.status_state == "complete", r.stderr
        assert run.n_frames >= k + 2
        assert run.times[-1] == pytest.approx(t_last + 0.03)


def test_serial_run_does_not_import_mpi4py():
    code = ("import sys, sphsim.cli, sphsim.parallel as p; assert p.world() is None; "
            "assert 'mpi4py' not in sys.modules")
    p = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


def test_emitters_on_ranks_and_resume_on_another_count(tmp_path):
    """The stream's particles get the serial ids and end where the serial run's do; a run
    on 2 ranks resumed on 3 ends where the serial run ends."""
    scene = HERE / "emitter_2d.toml"
    serial, par = (_job(tmp_path, scene, r, 1500) for r in (1, 3))
    assert serial["ids"].size > 250 + 100  # the block and what the nozzle brought
    np.testing.assert_array_equal(par["ids"], serial["ids"])
    assert np.abs(par["pos"] - serial["pos"]).max() < 1e-5 * 3.0
    whole, split = tmp_path / "whole.h5", tmp_path / "split.h5"
    _run(1, "-m", "sphsim", "run", scene, "-o", whole, "--quiet", "--set", "time.duration=0.3")
    _run(2, "-m", "sphsim", "run", scene, "-o", split, "--quiet", "--set", "time.duration=0.15")
    _run(3, "-m", "sphsim", "run", scene, "--resume", split, "--quiet", "--set",
         "time.duration=0.3")
    with sphsim.open_run(whole) as a, sphsim.open_run(split) as b:
        assert a.n_frames == b.n_frames
        fa, fb = (r.frame(r.n_frames - 1, ("position", "id")) for r in (a, b))
    o = np.argsort(fa["id"])
    np.testing.assert_array_equal(fa["id"][o], fb["id"])
    assert np.abs(fa["position"][o] - fb["position"]).max() < 1e-5 * 3.0


def test_a_scene_ranks_cannot_run_is_refused_once(tmp_path):
    scene = tmp_path / "periodic.toml"
    scene.write_text(DAM.read_text().replace('walls = "mirror"', 'periodic = [true, true]'))
    p = _run(2, "-m", "sphsim", "run", scene, "-o", tmp_path / "x.h5", check=False)
    assert p.returncode == 2
    lines = [x for x in p.stderr.splitlines() if x.startswith("sphsim: error:")]
    assert len(lines) == 1 and "every axis is periodic" in lines[0], p.stderr
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize("extra, words", [
    ('\n[solver]\nscheme = "dfsph"\n', "solver.scheme = 'dfsph' does not run on MPI ranks"),
    ('\n[density]\nmethod = "continuity"\n', "density.method = 'continuity' does not run"),
    ('\n[[probe]]\nname = "p1"\nat = [0.5, 0.02]\n', "probes, gauges and wall forces do not run"),
])
def test_what_ranks_do_not_run_yet_is_refused_once(tmp_path, extra, words):
    scene = tmp_path / "s.toml"
    scene.write_text(DAM.read_text() + extra)
    p = _run(2, "-m", "sphsim", "run", scene, "-o", tmp_path / "x.h5", check=False)
    assert p.returncode == 2, p.stderr
    lines = [x for x in p.stderr.splitlines() if x.startswith("sphsim: error:")]
    assert len(lines) == 1 and words in lines[0], p.stderr
    assert not (tmp_path / "x.h5").exists()


def test_more_ranks_than_particles_is_refused_once(tmp_path):
    scene = tmp_path / "two.toml"
    scene.write_text(DAM.read_text().replace("hi = [1.0, 1.0]", "hi = [0.08, 0.04]"))
    p = _run(3, "-m", "sphsim", "run", scene, "-o", tmp_path / "x.h5", check=False)
    assert p.returncode == 2, p.stderr
    lines = [x for x in p.stderr.splitlines() if x.startswith("sphsim: error:")]
    assert len(lines) == 1 and "2 particles cannot be split over 3 ranks" in lines[0], p.stderr
    assert not (tmp_path / "x.h5").exists()


def test_a_crash_on_one_rank_stops_every_rank(tmp_path):
    """An uncaught exception on rank 1 only (here: an injected one): every rank stops with
    a non-zero status and the traceback is shown, instead of rank 0 waiting for ever."""
    code = ("import sphsim.parallel as p; c = p.world(); c.barrier(); "
            "(c.rank == 1) and (1 / 0); c.barrier()")
    t0 = time.time()
    p = _run(2, "-c", code, check=False, timeout=120)
    assert p.returncode != 0
    assert "ZeroDivisionError" in p.stderr
    assert time.time() - t0 < 100
