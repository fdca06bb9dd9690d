"""The command line around a run: help and version, the built-in scene, --out and
--overwrite, the unstable exit, thread-count independence, and runs stopped by
Ctrl-C, SIGTERM or SIGKILL (readable file, exit 130, --resume bit for bit)."""

from __future__ import annotations

import re
import signal
import subprocess
import time

import click
import numpy as np
import pytest

from conftest import (assert_same_frames, read_frames, small_scene, sphsim_command, status_of,
                      write_scene)
from sphsim import __version__
from sphsim.cli import cli as sphsim_group
from sphsim.scene.loader import builtin_scene_text

pytestmark = pytest.mark.usefixtures("one_thread")


def ok(res):
    assert res.exit_code == 0, f"exit {res.exit_code}\n{res.output}\n{res.exception!r}"
    return res


# -- help, version ------------------------------------------------------------------------------

COMMANDS = sphsim_group.list_commands(click.Context(sphsim_group))


def test_every_command_is_listed():
    assert {"run", "check", "params", "render", "export", "bench"} <= set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_help_of_every_command(command, cli):
    res = ok(cli(command, "--help"))
    assert res.stdout.startswith(f"Usage: sphsim {command} ")
    assert len(res.stdout.splitlines()) > 3  # a description and options, not just a usage line
    assert ok(cli(command, "-h")).stdout == res.stdout


def test_top_level_help_lists_the_commands(cli):
    res = ok(cli("--help"))
    for command in COMMANDS:
        assert command in res.stdout


def test_version(cli):
    assert ok(cli("--version")).stdout.strip() == f"sphsim, version {__version__}"


def test_version_in_a_fresh_process():
    out = subprocess.run(sphsim_command() + ["--version"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == f"sphsim, version {__version__}"


# -- scene and output path ----------------------------------------------------------------------


def test_run_without_a_scene_runs_the_builtin_dam_break(in_tmp, cli):
    ok(cli("run", "--max-steps", "2", "--quiet"))
    assert sorted(p.name for p in in_tmp.iterdir()) == ["dambreak.h5", "dambreak.xmf"]
    frames = read_frames(in_tmp / "dambreak.h5")
    assert len(frames) >= 1 and len(frames[0]["id"]) == 10_000
    import h5py

    with h5py.File(in_tmp / "dambreak.h5", "r") as f:
        assert f["scene"][()].decode() == builtin_scene_text()
    st = status_of(in_tmp / "dambreak.h5")
    assert st["state"] == "interrupted" and "--max-steps" in st["message"] and st["step"] == 2


def test_out_overrides_the_scene_output_path(in_tmp, cli):
    write_scene("s.toml", small_scene(2))
    ok(cli("run", "s.toml", "--out", "other.h5", "--max-steps", "3", "-q"))
    assert (in_tmp / "other.h5").exists() and not (in_tmp / "small.h5").exists()
    ok(cli("run", "s.toml", "--max-steps", "3", "-q"))  # without --out: output.path
    assert (in_tmp / "small.h5").exists()


def test_an_existing_output_is_refused_unless_overwrite(in_tmp, cli):
    write_scene("s.toml", small_scene(2))
    ok(cli("run", "s.toml", "--max-steps", "2", "-q"))
    before = (in_tmp / "small.h5").read_bytes()
    res = cli("run", "s.toml", "--max-steps", "5", "-q")
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert res.stderr.startswith("sphsim: error: output small.h5 already exists; pass --overwrite")
    assert (in_tmp / "small.h5").read_bytes() == before  # untouched
    ok(cli("run", "s.toml", "--max-steps", "5", "-q", "--overwrite"))
    assert status_of(in_tmp / "small.h5")["step"] == 5


@pytest.mark.parametrize("args, part", [
    (["--out", "nowhere/out.h5"], "the folder nowhere does not exist"),
    (["--out", "."], "is a folder"),
    (["--threads", "0"], "--threads 0"),
    (["--max-steps", "-1"], "--max-steps must be 0 or more"),
    (["--resume", "a.h5", "--out", "b.h5"], "--resume and --out name different files"),
    (["--resume", "missing.h5"], "missing.h5 does not exist"),
    (["--set", "fluid.spacing=-1"], "[fluid] spacing"),
])
def test_bad_flags_exit_2_and_write_nothing(args, part, in_tmp, cli):
    write_scene("s.toml", small_scene(2))
    res = cli("run", "s.toml", "-q", *args)
    assert res.exit_code == 2, res.output
    assert isinstance(res.exception, SystemExit) and "Traceback" not in res.output
    assert res.stderr.count("\n") == 1 and part in res.stderr
    assert sorted(p.name for p in in_tmp.iterdir()) == ["s.toml"]


def test_check_validates_without_writing(in_tmp, cli):
    write_scene("s.toml", small_scene(2))
    res = ok(cli("check", "s.toml"))
    assert "ok: the scene is valid" in res.stdout and "particles  100 now" in res.stdout
    assert sorted(p.name for p in in_tmp.iterdir()) == ["s.toml"]


# -- unstable -----------------------------------------------------------------------------------


def test_an_unstable_run_exits_3_and_keeps_its_frames_and_the_failing_state(in_tmp, cli):
    write_scene("s.toml", small_scene(2))
    res = cli("run", "s.toml", "--set", "time.dt=0.05", "--set", "time.duration=1.0", "--out", "u.h5")
    assert res.exit_code == 3, res.output
    assert isinstance(res.exception, SystemExit) and "Traceback" not in res.output
    assert "warning    the fixed dt 0.05 s is above the CFL limit" in res.stderr
    assert "sphsim: UNSTABLE: the run went unstable at step" in res.stderr
    assert "keeps every frame written so far and the failing state" in res.stderr
    st = status_of(in_tmp / "u.h5")
    frames = read_frames(in_tmp / "u.h5")
    assert st["state"] == "unstable" and "Hint:" in st["message"]
    assert st["failed_frame"] == len(frames) - 1 >= 1
    last = frames[-1]
    assert last["step"] == st["step"] and last["time"] == pytest.approx(st["time"])
    # the failing state is what the watch saw: particles faster than watch.max_speed sound speeds
    speed = np.sqrt((last["velocity"].astype(float) ** 2).sum(axis=1))
    assert speed.max() > 3.0 * 20.0
    assert np.all(np.isfinite(frames[0]["position"]))
    from sphsim.io.reader import open_run

    with open_run(in_tmp / "u.h5") as run:
        assert run.status_state == "unstable" and run.n_frames == len(frames)


# -- thread count -------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_one_and_two_threads_give_identical_output(dim, tmp_path):
    scene = write_scene(tmp_path / "s.toml", small_scene(dim))
    out = {}
    for threads in (1, 2):
        path = tmp_path / f"t{threads}.h5"
        proc = subprocess.run(sphsim_command() + ["run", str(scene), "--out", str(path), "--threads",
                                                  str(threads), "--max-steps", "30", "-q"],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        out[threads] = read_frames(path)
    assert len(out[1]) >= 2 and out[1][-1]["step"] <= 30
    assert_same_frames(out[2], out[1])  # bit for bit; only /frames/wall may differ
    import h5py

    with h5py.File(tmp_path / "t2.h5", "r") as f:
        assert f.attrs["threads"] == 2


@pytest.mark.slow
def test_freshly_compiled_and_cached_code_give_identical_output(tmp_path):
    # a run that compiles its passes and one that loads them from the disk cache must agree
    # bit for bit: a --resume often runs the other kind of code than the run it continues
    import os

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["SPHSIM_CACHE_DIR"] = str(tmp_path / "cache")  # empty: the first run compiles
    env["SPHSIM_COMPILE_WORKERS"] = "1"  # ... every pass in its own process
    scene = write_scene(tmp_path / "s.toml", small_scene(2))
    out = []
    for k in range(2):
        path = tmp_path / f"c{k}.h5"
        proc = subprocess.run(sphsim_command() + ["run", str(scene), "--out", str(path), "--threads", "1",
                                                  "--max-steps", "40"],
                              capture_output=True, text=True, timeout=600, env=env)
        assert proc.returncode == 0, proc.stderr
        # the cold start says it compiles (and in how many processes); the warm one does not
        assert ("compiling  the solver for this scene's choices, in 1 process " in proc.stderr) == (k == 0)
        out.append(read_frames(path))
    assert any((tmp_path / "cache").rglob("*.nbi"))  # the second run had a cache to load
    assert_same_frames(out[1], out[0])


# -- stopped runs -------------------------------------------------------------------------------
# A 2D scene of 1,600 particles, 20 frames over ~1,500 steps (a few seconds): long enough
# to be stopped after its third frame, short enough to run to the end as the reference.

LONG = small_scene(2)
LONG["domain"]["hi"] = [1.0, 0.6]
LONG["fluid"]["spacing"] = 0.01
LONG["time"]["duration"] = 0.2
LONG["output"] = {"path": "long.h5", "interval": 0.01}
LONG["block"] = [{"lo": [0.0, 0.0], "hi": [0.4, 0.4]}]


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    """(scene path, frames of the uninterrupted run)."""
    from click.testing import CliRunner

    d = tmp_path_factory.mktemp("long")
    scene = write_scene(d / "long.toml", LONG)
    res = CliRunner().invoke(sphsim_group, ["run", str(scene), "--out", str(d / "ref.h5"), "-q"],
                             prog_name="sphsim")
    assert res.exit_code == 0, res.output
    frames = read_frames(d / "ref.h5")
    assert len(frames) == 21 and status_of(d / "ref.h5")["state"] == "complete"
    return scene, frames


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_and_stop(scene, out, sig, frames=3, timeout=300, before=None):
    """Start `sphsim run` in a fresh process, send `sig` once `frames` frames are written
    (calling before(proc) first, while it runs)."""
    # ctrl-c as at a terminal: a shell starts a background job (a CI runner's, say) with
    # SIGINT ignored, which the run, like any program, inherits and keeps
    proc = subprocess.Popen(sphsim_command() + ["run", str(scene), "--out", str(out), "--threads", "1",
                                                "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_default_sigint)
    t0 = time.monotonic()
    try:
        while True:
            if proc.poll() is not None:
                pytest.fail(f"the run ended (status {proc.returncode}) before it could be stopped:\n"
                            f"{proc.stderr.read()}")
            if time.monotonic() - t0 > timeout:
                pytest.fail("no frames appeared")
            if out.exists():
                try:
                    if len(read_frames(out)) >= frames:
                        break
                except (OSError, KeyError, ValueError, RuntimeError):
                    pass  # caught between writes; try again
            time.sleep(0.005)
        if before is not None:
            before(proc)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_an_interrupted_run_exits_130_and_resumes_bit_for_bit(sig, long_run, tmp_path, cli):
    scene, ref = long_run
    out = tmp_path / "int.h5"
    rc, err = start_and_stop(scene, out, sig)
    assert rc == 130, err
    assert "Traceback" not in err and "sphsim: interrupted at t = " in err
    assert f"--resume {out}" in err
    st = status_of(out)
    assert st["state"] == "interrupted"
    part = read_frames(out)
    assert 3 <= len(part) < len(ref)
    assert_same_frames(part, ref[: len(part)])
    ok(cli("run", str(scene), "--resume", str(out), "-q"))
    assert status_of(out)["state"] == "complete"
    assert_same_frames(read_frames(out), ref)


@pytest.mark.slow
def test_a_killed_run_leaves_a_readable_file_that_resumes_bit_for_bit(long_run, tmp_path, cli):
    scene, ref = long_run
    out = tmp_path / "killed.h5"
    refused = []

    def resume_while_running(proc):
        # the file names its live writer: resuming it now must be refused, not rebuilt
        res = cli("run", str(scene), "--resume", str(out), "-q")
        refused.append((res.exit_code, res.stderr, proc.poll()))

    rc, _ = start_and_stop(scene, out, signal.SIGKILL, before=resume_while_running)
    assert rc == -signal.SIGKILL
    code, err, running = refused[0]
    assert running is None, "the run ended before the refusal could be checked"
    assert code == 2 and "is still being written by process" in err, err
    from sphsim.io.reader import open_run

    with open_run(out) as run:  # opens, and says what it knows: still "running"
        assert run.status_state == "running"
        n = run.n_frames
        assert 3 <= n < len(ref)
        np.testing.assert_array_equal(run.frame(n - 1, ("position",))["position"], ref[n - 1]["position"])
    part = read_frames(out)
    assert_same_frames(part, ref[: len(part)])  # every frame before the kill is intact
    ok(cli("run", str(scene), "--resume", str(out), "-q"))
    assert status_of(out)["state"] == "complete"
    assert_same_frames(read_frames(out), ref)


def test_top_level_help_lists_each_command_once_and_imports_no_solver():
    out = subprocess.run(sphsim_command() + ["--help"], capture_output=True, text=True, timeout=120,
                         env={**__import__("os").environ, "PYTHONPROFILEIMPORTTIME": "1"})
    assert out.returncode == 0, out.stderr
    for command in COMMANDS:
        assert len(re.findall(rf"^  {command} ", out.stdout, re.M)) == 1, command
    imported = {line.split("|")[-1].strip() for line in out.stderr.splitlines() if "|" in line}
    assert "click" in imported  # (the import list was read)
    assert not {"numba", "numpy", "h5py", "pyvista", "matplotlib"} & imported


@pytest.mark.parametrize("command, module, extra", [("render", "pyvista", "render"),
                                                     ("export", "pyvista", "render"),
                                                     ("bench", "matplotlib", "plot")])
def test_a_command_whose_extra_is_missing_says_what_to_install(command, module, extra, in_tmp,
                                                               cli, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == module
                        else real(name, *a))
    (in_tmp / "x.h5").write_bytes(b"")
    args = ["--plot", "p.png", "--particles", "500"] if command == "bench" else ["x.h5"]
    res = cli(command, *args)
    assert res.exit_code == 2, res.output
    assert res.stderr.strip() == (f"sphsim: error: {'--plot' if command == 'bench' else 'sphsim ' + command} "
                                  f"needs {module}, which is not installed: pip install 'sphsim[{extra}]'")


@pytest.mark.slow
def test_a_second_overwrite_run_is_refused_while_the_first_runs(long_run, tmp_path, cli):
    # two `--overwrite` runs on one file: the first run's result was lost and the sidecar
    # described the other; now the second is refused while the first holds the file
    scene, ref = long_run
    out = tmp_path / "o.h5"
    out.write_bytes(b"an older result")
    proc = subprocess.Popen(sphsim_command() + ["run", str(scene), "--out", str(out), "--threads", "1",
                                                "-q", "--overwrite"], stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while True:
            assert proc.poll() is None, proc.stderr.read()
            try:
                if len(read_frames(out)) >= 2:
                    break
            except (OSError, KeyError, ValueError, RuntimeError):
                pass
            assert time.monotonic() - t0 < 300
            time.sleep(0.01)
        res = cli("run", str(scene), "--out", str(out), "-q", "--overwrite")
        assert res.exit_code == 2, res.output
        assert f"output {out} is being written by another sphsim run (process {proc.pid})" in res.stderr
        assert proc.wait(timeout=300) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert status_of(out)["state"] == "complete"
    assert_same_frames(read_frames(out), ref)
    assert out.with_suffix(".xmf").read_text().count('<Grid Name="frame"') == len(ref)
