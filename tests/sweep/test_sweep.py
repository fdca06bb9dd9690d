"""`sphsim sweep` (docs/sweep.md): a study's files are those of separate `sphsim run`s, bit
for bit; a killed worker's run resumes from its file on another worker, equal to an
uninterrupted run; a study stopped with Ctrl-C continues with the same command, skipping
what it finished; a changed axis value is a new run; an unstable run is recorded, not
retried; a bad axis is refused before anything runs; `bench --accuracy` gives the same
numbers through the cluster. One LocalCluster of 2 worker processes x 1 Numba thread serves
the module; the scenes are small_scene's 100 particles (its compiled passes are shared with
the rest of the suite), a 1,600-particle one where a run must last long enough to be
stopped."""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import h5py
import numpy as np
import pytest

import sphsim
from conftest import assert_same_frames, read_frames, small_scene, sphsim_command, status_of, write_scene
from sphsim.sweep import engine

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def cluster():
    c = engine.local_cluster(2, 1, dashboard=None)
    yield c
    c.close()


def ok(res):
    assert res.exit_code == 0, f"exit {res.exit_code}\n{res.output}\n{res.exception!r}"
    return res


def write_study(path, text: str):
    path.write_text(text, encoding="utf-8")
    return path


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def same_file_content(a, b) -> None:
    """Two run files hold the same run: every frame bit for bit, and the same scene text
    and resolved parameters (what differs is when and where: created, pid, wall times)."""
    assert_same_frames(read_frames(a), read_frames(b))
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert fa["scene"][()] == fb["scene"][()]
        assert json.loads(fa["parameters"][()]) == json.loads(fb["parameters"][()])


STUDY = """
[study]
scene = "small.toml"
folder = "runs"
[axes]
time.cfl = [0.2, 0.3]
"viscosity.nu" = {{start = 1e-3, stop = 2e-3, num = 2}}
[[probe]]
name = "p_floor"
field = "pressure"
at = [0.1, 0.01]
"""


# -- a study is its runs -------------------------------------------------------------------------


def test_a_study_gives_the_files_of_separate_runs_and_a_changed_value_is_a_new_run(
        tmp_path, cluster, cli, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_scene(tmp_path / "small.toml", small_scene(2))
    study = write_study(tmp_path / "study.toml", STUDY.format())
    rows = sphsim.sweep(study, client=cluster.client)
    assert [r["status"] for r in rows] == ["complete"] * 4
    assert {(r["time.cfl"], r["viscosity.nu"]) for r in rows} == {
        (c, n) for c in (0.2, 0.3) for n in (1e-3, 2e-3)}
    assert len({r["worker"] for r in rows}) == 2  # both workers took runs
    assert all(r["threads"] == 1 and r["action"] == "ran" for r in rows)
    # each worker process was started with NUMBA_NUM_THREADS = 1 (its pool never grows)
    assert set(cluster.client.run(lambda: __import__("numba").config.NUMBA_NUM_THREADS).values()) == {1}
    folder = tmp_path / "runs"
    for r in rows:
        ref = tmp_path / f"ref{r['run']}.h5"
        ok(cli("run", "small.toml", "--set", f"time.cfl={r['time.cfl']!r}", "--set",
               f"viscosity.nu={r['viscosity.nu']!r}", "--out", ref, "-q"))
        same_file_content(folder / r["file"], ref)
        assert r["steps"] == read_frames(ref)[-1]["step"] and r["particles"] == 100
        assert np.isfinite(r["probe.p_floor"]) and r["probe.p_floor"] > 0  # Pa, under water
    # the table on disk is the one returned
    doc = json.loads((folder / "study.json").read_text())
    assert [r["hash"] for r in doc["rows"]] == [r["hash"] for r in rows]
    assert (folder / "study.csv").read_text().splitlines()[0].startswith("run,time.cfl,viscosity.nu,")

    # one changed axis value: two new runs; the other two are skipped, their files untouched
    before = {r["file"]: digest(folder / r["file"]) for r in rows}
    write_study(study, STUDY.format().replace("[0.2, 0.3]", "[0.2, 0.35]"))
    again = sphsim.sweep(study, client=cluster.client)
    acts = {r["time.cfl"]: [] for r in again}
    for r in again:
        acts[r["time.cfl"]].append(r["action"])
    assert acts == {0.2: ["skipped", "skipped"], 0.35: ["ran", "ran"]}
    for r in again:
        if r["action"] == "skipped":
            assert digest(folder / r["file"]) == before[r["file"]]
        else:
            assert r["file"] not in before
    assert all(digest(folder / f) == d for f, d in before.items())  # the old runs stay too

    # --report rebuilds the same table from the files alone, and plots
    (folder / "study.csv").unlink()
    res = ok(cli("sweep", study, "--report", "--metric", "probe.p_floor", "--axis", "viscosity.nu"))
    assert "table      4 runs (4 complete)" in res.stderr
    png = folder / "probe.p_floor_vs_viscosity.nu.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rebuilt = json.loads((folder / "study.json").read_text())["rows"]
    for a, b in zip(rebuilt, again):
        for k in ("hash", "status", "steps", "frames", "wall_s", "probe.p_floor"):
            assert a[k] == b[k], k


def test_an_unstable_run_is_recorded_and_not_retried(tmp_path, cluster, cli):
    write_scene(tmp_path / "small.toml", small_scene(2))
    study = write_study(tmp_path / "u.toml", '[study]\nscene = "small.toml"\nset = '
                        '["time.duration=0.2"]\n[axes]\n"time.dt" = [0.0, 0.005]\n')
    rows = sphsim.sweep(study, client=cluster.client)
    assert [r["status"] for r in rows] == ["complete", "unstable"]
    bad = rows[1]
    assert "went unstable at step" in bad["message"] and bad["t_end"] < 0.2
    path = tmp_path / "u" / bad["file"]
    assert status_of(path)["state"] == "unstable"
    before = digest(path)
    # again, through the command and the cluster's scheduler file: nothing is run again
    sched = tmp_path / "scheduler.json"
    # (the address is what a scheduler file gives a client; Client.write_scheduler_file dumps
    # scheduler_info, whose worker metrics may have tuple keys json refuses)
    sched.write_text(json.dumps({"type": "Scheduler", "address": cluster.client.scheduler.address}))
    res = ok(cli("sweep", study, "--scheduler-file", sched))
    assert "1 finished (skipped), 1 unstable (recorded, not retried), 0 to resume" in res.stderr
    again = json.loads((tmp_path / "u" / "study.json").read_text())["rows"]
    assert [r["action"] for r in again] == ["skipped", "skipped"]
    assert again[1]["status"] == "unstable" and digest(path) == before


# -- fault tolerance ----------------------------------------------------------------------------

# 1,600 particles, 0.4 s of scene time in ~2,900 steps (~1.5 s on one core): long enough to
# be stopped after a few of its 21 frames
LONG = small_scene(2)
LONG["domain"]["hi"] = [1.0, 0.6]
LONG["fluid"]["spacing"] = 0.01
LONG["time"]["duration"] = 0.4
LONG["output"] = {"path": "long.h5", "interval": 0.02}
LONG["block"] = [{"lo": [0.0, 0.0], "hi": [0.4, 0.4]}]


def wait_for_frames(path, frames: int, timeout: float = 120.0, alive=lambda: True) -> None:
    t0 = time.monotonic()
    while True:
        assert alive(), "the study ended before it could be stopped"
        assert time.monotonic() - t0 < timeout, f"{path} did not reach {frames} frames"
        if path.exists():
            try:
                if len(read_frames(path)) >= frames:
                    return
            except (OSError, KeyError, ValueError, RuntimeError):
                pass  # caught between writes
        time.sleep(0.005)


@pytest.mark.slow
def test_a_killed_worker_s_run_resumes_from_its_file_on_another_worker(tmp_path, cluster, cli):
    write_scene(tmp_path / "long.toml", LONG)
    study = write_study(tmp_path / "k.toml", '[study]\nscene = "long.toml"\n[axes]\n'
                        '"viscosity.alpha" = [0.1]\n')
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(rows=sphsim.sweep(study, client=cluster.client)))
    th.start()
    try:
        folder = tmp_path / "k"
        wait_for_frames_in = lambda: next(iter(folder.glob("*.h5")), None)  # noqa: E731
        t0 = time.monotonic()
        while wait_for_frames_in() is None:
            assert th.is_alive() and time.monotonic() - t0 < 120
            time.sleep(0.01)
        path = wait_for_frames_in()
        wait_for_frames(path, 3, alive=th.is_alive)
        pid = int(re.search(r"pid (\d+)", status_of(path)["message"]).group(1))
        pids = {p: a for a, p in cluster.client.run(os.getpid).items()}
        assert pid in pids  # a worker process writes the file
        with h5py.File(path, "r", swmr=True) as f:
            walls = f["frames/wall"][:3].copy()
        os.kill(pid, signal.SIGKILL)
    finally:
        th.join(timeout=300)
    assert not th.is_alive()
    row = out["rows"][0]
    assert row["status"] == "complete" and row["action"] == "resumed", row
    assert row["resumed_from_step"] > 0 and row["worker"] != pids[pid]
    ref = tmp_path / "ref.h5"
    ok(cli("run", tmp_path / "long.toml", "--set", "viscosity.alpha=0.1", "--out", ref, "-q"))
    same_file_content(path, ref)  # the resumed run is the uninterrupted one, bit for bit
    with h5py.File(path, "r") as f:  # and its first frames were kept, not written again
        np.testing.assert_array_equal(f["frames/wall"][:3], walls)


@pytest.mark.slow
def test_a_study_stopped_with_ctrl_c_continues_with_the_same_command(tmp_path, cluster, cli):
    write_scene(tmp_path / "long.toml", LONG)
    study = write_study(tmp_path / "c.toml", '[study]\nscene = "long.toml"\n[axes]\n'
                        '"time.duration" = [0.04, 0.4]\n')  # one to finish, one to stop
    folder = tmp_path / "c"
    proc = subprocess.Popen(sphsim_command() + ["sweep", str(study), "--workers", "2", "--threads",
                                                "1", "-q"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        t0 = time.monotonic()
        while True:  # stop it once a run has finished and another is well short of its end
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() - t0 < 180, "no run finished"
            states = []
            for p in folder.glob("*.h5"):
                try:
                    with h5py.File(p, "r", swmr=True) as f:
                        frames = f["frames/time"].shape[0]
                    states.append((status_of(p)["state"], frames))
                except (OSError, KeyError, ValueError):
                    pass
            if any(s == "complete" for s, _ in states) and any(
                    s == "running" and 2 <= n <= 10 for s, n in states):
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and f"with the same command: sphsim sweep {study}" in err
    finished = {}
    stopped = []
    for p in folder.glob("*.h5"):
        st = status_of(p)["state"]
        if st == "complete":
            finished[p.name] = digest(p)
        else:
            stopped.append(st)
    assert len(finished) == 1
    # the runs under way were stopped at a step's end and their files closed, not killed
    assert stopped and set(stopped) == {"interrupted"}
    # the same command again (here on the module's cluster through --scheduler)
    res = ok(cli("sweep", study, "--scheduler", cluster.client.scheduler.address, "--threads", "1"))
    assert f"folder     {len(finished)} finished (skipped)" in res.stderr
    assert f"{len(stopped)} to resume" in res.stderr
    rows = json.loads((folder / "study.json").read_text())["rows"]
    assert [r["status"] for r in rows] == ["complete"] * 2
    for r in rows:
        if r["file"] in finished:
            assert r["action"] == "skipped" and digest(folder / r["file"]) == finished[r["file"]]
    resumed = [r for r in rows if r["action"] == "resumed"]
    assert len(resumed) == len(stopped) and all(r["resumed_from_step"] > 0 for r in resumed)



def test_a_file_killed_before_its_first_frame_starts_again(tmp_path, cli):
    # (in this process: the task as a worker calls it)
    from sphsim.io.writer import Writer
    from sphsim.scene.loader import load_scene
    from sphsim.solver.simulation import Simulation
    from sphsim.sweep.driver import specs, state_of
    from sphsim.sweep.study import load_study
    from sphsim.sweep.task import run_one

    write_scene(tmp_path / "small.toml", small_scene(2))
    st = load_study(write_study(tmp_path / "e.toml", '[study]\nscene = "small.toml"\n[axes]\n'
                                '"time.cfl" = [0.2]\n'))
    spec = specs(st, 1)[0]
    path = st.folder / st.runs[0].file
    st.folder.mkdir()
    w = Writer.create(path, Simulation(load_scene(tmp_path / "small.toml", ["time.cfl=0.2"])))
    w.f.close()  # as a kill leaves it: "running", no frame, no checkpoint,
    w.lock.release()  # and its lock gone with the process
    assert state_of(path) == "partial" and status_of(path)["state"] == "running"
    row = run_one(spec)
    assert row["status"] == "complete" and row["action"] == "ran"
    ref = tmp_path / "ref.h5"
    ok(cli("run", tmp_path / "small.toml", "--set", "time.cfl=0.2", "--out", ref, "-q"))
    same_file_content(path, ref)


# -- bad input ----------------------------------------------------------------------------------

BAD = [
    ('[axes]\n"fluid.spaceing" = [0.02]\n', "[axes] fluid.spaceing: unknown parameter; did you mean fluid.spacing?"),
    ('[axes]\nfluid.spacing = [0.02, -1.0]\n', "[axes] fluid.spacing = -1.0: -1 is out of range"),
    ('[axes]\n"time.cfl" = ["fast"]\n', '[axes] time.cfl = "fast": expected a number'),
    ('[axes]\n"block.3.seed" = [1, 2]\n', "[axes] block.3.seed: the scene has 1 [[block]] entries"),
    ('[axes]\n"time.cfl" = {start = 0.1, stop = 0.3}\n', "[axes] time.cfl: give the range either num"),
    ('[[zip]]\n"time.cfl" = [0.1, 0.2]\n"eos.sound_speed" = [20.0]\n',
     "[[zip]] #0: its lists must have the same length (time.cfl: 2, eos.sound_speed: 1)"),
    # each value is fine on its own; run 1's scene as a whole is not (its block holds no particle)
    ('[axes]\n"fluid.spacing" = [0.02, 0.25]\n', "run 1 (fluid.spacing = 0.25): "),
    ('[study]\nset = ["time.cfl=0.2"]\n[axes]\n"time.cfl" = [0.3]\n', "time.cfl is also fixed in [study] set"),
    ('[axis]\n"time.cfl" = [0.3]\n', "[axis]: unknown table; did you mean [axes]?"),
]


@pytest.mark.parametrize("body,part", BAD, ids=[b[1][:40] for b in BAD])
def test_a_bad_axis_is_refused_before_any_run_naming_the_key(body, part, tmp_path, cli):
    write_scene(tmp_path / "small.toml", small_scene(2))
    if body.startswith("[study]"):
        text = body.replace("[study]\n", '[study]\nscene = "small.toml"\n', 1)
    else:
        text = '[study]\nscene = "small.toml"\n' + body
    study = write_study(tmp_path / "bad.toml", text)
    res = cli("sweep", study)
    assert res.exit_code == 2, res.output
    err = res.stderr.strip()
    assert err.startswith(f"sphsim: error: {study}: ") and part in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in res.output
    assert not (tmp_path / "bad").exists()  # nothing was written, no cluster was started


def test_dry_run_lists_every_run_and_writes_nothing(tmp_path, cli):
    write_scene(tmp_path / "small.toml", small_scene(2))
    study = write_study(tmp_path / "d.toml", '[study]\nscene = "small.toml"\n[axes]\n'
                        '"time.cfl" = {start = 0.1, stop = 0.3, step = 0.1}\n[[zip]]\n'
                        '"eos.sound_speed" = [20.0, 30.0]\n"viscosity.nu" = [1e-3, 2e-3]\n'
                        '[repeat]\ncount = 2\nkey = "block.0.seed"\n')
    res = ok(cli("sweep", study, "--dry-run"))
    out = res.stdout
    assert "12 runs (time.cfl x 3, eos.sound_speed + viscosity.nu x 2, repeat x 2)" in out
    lines = [ln for ln in out.splitlines() if re.match(r"^\s+\d+\s+new\s", ln)]
    assert len(lines) == 12
    files = {ln.split()[3] for ln in lines}
    assert len(files) == 12 and all(f.endswith(".h5") for f in files)
    assert "time.cfl=0.3, eos.sound_speed=30.0, viscosity.nu=0.002, repeat 1" in out
    # block 0 has no jitter, so its seeds change nothing: said before anything runs
    assert "the 2 repeats will be equal; set block.0.jitter" in out
    assert not (tmp_path / "d").exists()


def test_sphsim_sweep_is_the_api_before_and_after_the_package_is_imported():
    # sphsim.sweep is both the package and the function: lazily the function, and once the
    # package is imported (Python then sets the attribute to it) the callable package
    import inspect

    fn = sphsim.__getattr__("sweep")
    assert callable(fn) and callable(sphsim.sweep)
    assert list(inspect.signature(fn).parameters)[:2] == ["study", "client"]
    code = ("import sphsim, inspect; f = sphsim.sweep; import sphsim.sweep.study; "
            "print(f.__name__, callable(sphsim.sweep), type(sphsim.sweep).__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["sweep", "True", "_CallableModule"], out.stderr



# -- bench --accuracy through the same machinery ------------------------------------------------


def test_bench_accuracy_points_on_the_cluster_equal_those_run_here(cluster):
    from sphsim.bench import speed

    knobs = [("time.cfl", "=", [0.5])]
    dur = {"tank2d": 0.03, "martin_moyce_2d": 0.03}
    here = speed.run_accuracy(list(dur), knobs, dur)
    there = speed.run_accuracy(list(dur), knobs, dur, cluster=cluster)
    assert len(here) == len(there) == 2
    for a, b in zip(here, there):
        assert a.keys() == b.keys()
        for k in a:
            if "wall_s" in k or "compile_s" in k or "pareto" in k:
                continue  # timings (and what is decided on them)
            assert a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]), k  # equal, or both nan


# -- metrics ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,overrides,close", [
    ("tank2d", ["time.duration=0.2", "output.interval=0.005", "fluid.spacing=0.04"],
     ["p_rms", "p_bottom", "drift_rms", "surface_drop"]),
    ("martin_moyce_2d", ["time.duration=0.2", "fluid.spacing=0.005715"],
     ["front_rel_rms", "height_rel_rms", "front_Z_end", "height_H_end"]),
])
def test_a_reference_scene_s_runs_carry_bench_accuracy_s_metrics(name, overrides, close, tmp_path,
                                                                 cluster):
    # read back from the frames, they match the live run's (sampled every step) within the
    # sampling: the frames' time mean of the pressure, the table times between frames
    from sphsim.accuracy.metrics import run_reference

    ax = overrides[-1].split("=")
    study = write_study(tmp_path / "m.toml", f'[study]\nscene = "{name}"\nset = '
                        f'{json.dumps(overrides[:-1])}\n[axes]\n"{ax[0]}" = [{ax[1]}]\n')
    row = sphsim.sweep(study, client=cluster.client)[0]
    live = run_reference(name, overrides)
    assert row["status"] == "complete"
    missing = set(live) - set(row) - {"compile_s", "unstable"}
    assert not missing
    for k in ("steps", "particles", "mass_error", "t_end"):
        assert row[k] == live[k], k
    for k in close:
        assert row[k] == pytest.approx(live[k], rel=0.05, abs=1e-6), k


def test_the_docs_name_every_column_and_study_key():
    from conftest import ROOT
    from sphsim.sweep import study, table

    doc = (ROOT / "docs" / "sweep.md").read_text()
    for col in table.FIRST + table.LATER:
        assert f"`{col}`" in doc, col
    for key in study.TABLES["study"] | study.TABLES["repeat"] | study.TABLES["probe"]:
        assert re.search(rf"^{key} = ", doc, re.M), key
