"""Who may write what (sphsim/io/files.py): the one rule for the run file and its XDMF
sidecar, render's and export's outputs, the lock a run holds on its file, a scene's
output.path, and what a failed write leaves; then the read side of killed and cut-short
files (repair, truncation) and resume's check of the scene."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from conftest import read_frames, small_scene, status_of, write_scene

try:
    from . import _synth
except ImportError:  # tests/ is not a package
    import _synth

pytestmark = pytest.mark.usefixtures("one_thread")


def refused(res, words):
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sphsim: error: "), res.stderr
    assert words in lines[0], lines[0]


@pytest.fixture
def scene(in_tmp):
    return write_scene("s.toml", small_scene(2))


# -- the run file and its sidecar ---------------------------------------------------------


def test_an_output_named_like_its_sidecar_is_refused(scene, in_tmp, cli):
    refused(cli("run", scene, "--out", "data.xmf", "-q", "--max-steps", "1"),
            ".xmf is the name of the XDMF sidecar")
    assert sorted(p.name for p in in_tmp.iterdir()) == ["s.toml"]


@pytest.mark.parametrize("out", ["r.h5", "noext"])
def test_an_existing_sidecar_is_kept_unless_overwrite(out, scene, in_tmp, cli):
    side = in_tmp / (os.path.splitext(out)[0] + ".xmf")
    side.write_text("precious")
    refused(cli("run", scene, "--out", out, "-q", "--max-steps", "1"), "its XDMF sidecar")
    assert side.read_text() == "precious" and not (in_tmp / out).exists()
    res = cli("run", scene, "--out", out, "-q", "--max-steps", "1", "--overwrite")
    assert res.exit_code == 0, res.output
    assert "<Xdmf" in side.read_text()


def test_a_sidecar_that_is_a_link_is_never_followed(scene, in_tmp, cli):
    (in_tmp / "victim.txt").write_text("precious")
    os.symlink("victim.txt", in_tmp / "s.xmf")
    for extra in ([], ["--overwrite"]):
        refused(cli("run", scene, "--out", "s.h5", "-q", "--max-steps", "1", *extra),
                "is a symbolic link, not a regular file")
    assert (in_tmp / "victim.txt").read_text() == "precious"
    assert not (in_tmp / "s.h5").exists()


def _special_file(path):
    """A copy of /dev/full where root may make device nodes, else a FIFO."""
    try:
        st = os.stat("/dev/full")
        os.mknod(path, 0o666 | stat.S_IFCHR, st.st_rdev)
        return "a device"
    except (OSError, AttributeError):
        os.mkfifo(path)
        return "a FIFO"


def test_a_device_or_fifo_is_never_replaced(scene, in_tmp, cli):
    kind = _special_file(in_tmp / "dev.h5")
    refused(cli("run", scene, "--out", "dev.h5", "-q", "--max-steps", "1", "--overwrite"),
            f"is {kind}, not a regular file")
    mode = os.lstat(in_tmp / "dev.h5").st_mode
    assert (stat.S_ISCHR(mode) if kind == "a device" else stat.S_ISFIFO(mode))


def test_a_second_writer_is_refused_while_a_run_holds_its_file(scene, in_tmp, cli):
    from sphsim.io.writer import Writer
    from sphsim.scene.loader import load_scene
    from sphsim.solver.simulation import Simulation

    sim = Simulation(load_scene(scene))
    w = Writer.create(in_tmp / "o.h5", sim)  # a run in progress: it holds o.h5
    try:
        sim.run(w, max_steps=2)
        before = read_frames(in_tmp / "o.h5")
        refused(cli("run", scene, "--out", "o.h5", "-q", "--max-steps", "1", "--overwrite"),
                f"output o.h5 is being written by another sphsim run (process {os.getpid()})")
        refused(cli("run", scene, "--resume", "o.h5", "-q"), "is still being written by process")
        assert len(read_frames(in_tmp / "o.h5")) == len(before) >= 1
    finally:
        w.close("complete", "", sim)
    # once the first run has ended, --overwrite replaces it
    assert cli("run", scene, "--out", "o.h5", "-q", "--max-steps", "1", "--overwrite").exit_code == 0
    assert status_of(in_tmp / "o.h5")["step"] == 1


def test_the_lock_is_released_when_a_writer_dies(scene, in_tmp):
    from sphsim.io.files import FileLock, is_locked

    (in_tmp / "o.h5").write_bytes(b"x")
    code = f"import os; from sphsim.io.files import FileLock; FileLock({str(in_tmp / 'o.h5')!r}); os.kill(os.getpid(), 9)"
    subprocess.run([sys.executable, "-c", code])
    assert not is_locked(in_tmp / "o.h5")
    lock = FileLock(in_tmp / "o.h5")
    assert is_locked(in_tmp / "o.h5")  # (seen from another descriptor of this process too)
    lock.release()
    assert not is_locked(in_tmp / "o.h5")


# -- a scene's output.path ------------------------------------------------------------------


@pytest.mark.parametrize("path, why", [("../x.h5", "leaves it (..)"), ("/tmp/x.h5", "is absolute"),
                                       ("link/x.h5", "goes through the symbolic link link")])
def test_a_scene_writes_only_inside_the_working_folder(path, why, in_tmp, cli, tmp_path_factory):
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    os.symlink(elsewhere, in_tmp / "link")
    t = small_scene(2)
    t["output"]["path"] = path
    write_scene("s.toml", t)
    refused(cli("run", "s.toml", "-q", "--max-steps", "1"), f"[output] path {path!r} {why}")
    refused(cli("check", "s.toml"), f"[output] path {path!r} {why}")
    assert list(elsewhere.iterdir()) == [] and not (in_tmp.parent / "x.h5").exists()
    # the same path on the command line is the user's own choice
    res = cli("run", "s.toml", "-q", "--max-steps", "1", "--out", elsewhere / "x.h5")
    assert res.exit_code == 0, res.output
    assert (elsewhere / "x.h5").exists()


def test_the_summary_says_where_the_run_writes(scene, in_tmp, cli):
    res = cli("run", scene, "--max-steps", "0")
    assert res.exit_code == 0, res.output
    assert f"output     {in_tmp / 'small.h5'}: " in res.stderr


# -- render and export follow the same rule -------------------------------------------------


def test_export_keeps_earlier_files_unless_overwrite(tmp_path, cli):
    path = _synth.block_2d(tmp_path / "keep.h5", n_frames=2)
    (tmp_path / "keep_vtk").mkdir()
    (tmp_path / "keep_vtk" / "keep.pvd").write_text("precious")
    refused(cli("export", path, "-q"), "keep.pvd already exists; pass --overwrite")
    assert (tmp_path / "keep_vtk" / "keep.pvd").read_text() == "precious"
    assert sorted(os.listdir(tmp_path / "keep_vtk")) == ["keep.pvd"]
    assert cli("export", path, "-q", "--overwrite").exit_code == 0
    assert "keep_00001.vtu" in (tmp_path / "keep_vtk" / "keep.pvd").read_text()


def test_render_keeps_an_existing_movie_unless_overwrite(tmp_path, cli):
    path = _synth.block_2d(tmp_path / "keep.h5", n_frames=2)
    (tmp_path / "keep.mp4").write_bytes(b"precious")
    refused(cli("render", path, "-q"), "keep.mp4 already exists; pass --overwrite")
    os.symlink("keep.mp4", tmp_path / "link.mp4")
    refused(cli("render", path, "-q", "--out", tmp_path / "link.mp4", "--overwrite"),
            "is a symbolic link")
    assert (tmp_path / "keep.mp4").read_bytes() == b"precious"


def test_a_failed_export_leaves_no_empty_folder(tmp_path, cli):
    path = _synth.block_2d(tmp_path / "b.h5", n_frames=2)
    with h5py.File(path, "a") as f:  # a position dataset of strings
        del f["particles/position"]
        f["particles/position"] = np.array([b"x"] * f["particles/density"].shape[0])
    refused(cli("export", path, "-q"), "/particles/position holds")
    assert not (tmp_path / "b_vtk").exists()


# -- what a failed write leaves --------------------------------------------------------------


def test_a_full_disk_leaves_an_error_status_and_a_sidecar_of_the_frames(scene, in_tmp, cli,
                                                                        monkeypatch):
    real = h5py.Dataset.__setitem__
    calls = {"n": 0}

    def flaky(self, key, value):
        if self.name == "/particles/position":
            calls["n"] += 1
            if calls["n"] == 4:
                raise OSError(28, "No space left on device")
        return real(self, key, value)

    monkeypatch.setattr(h5py.Dataset, "__setitem__", flaky)
    res = cli("run", scene, "--out", "o.h5", "-q")
    monkeypatch.setattr(h5py.Dataset, "__setitem__", real)
    assert res.exit_code == 4, res.output
    st = status_of(in_tmp / "o.h5")
    assert st["state"] == "error" and "No space left" in st["message"]
    assert (in_tmp / "o.xmf").read_text().count('<Grid Name="frame"') == 3


# -- killed and cut-short files ---------------------------------------------------------------


def killed_copy(path):
    """Mark a run file as a SWMR writer killed mid-run leaves it."""
    code = textwrap.dedent(f"""
        import os, h5py
        f = h5py.File({str(path)!r}, "a", libver=("v110", "v114"))
        f.swmr_mode = True
        f["frames/time"][0] = 0.0
        f.flush()
        os._exit(0)  # no close: as if killed
    """)
    subprocess.run([sys.executable, "-c", code], check=True)
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")


def test_repair_makes_a_killed_run_readable_by_plain_h5py(tmp_path, cli):
    path = _synth.block_2d(tmp_path / "k.h5", state="running")
    killed_copy(path)
    res = cli("repair", path)
    assert res.exit_code == 0, res.output
    assert "cleared the marks" in res.stderr and "'interrupted'" in res.stderr
    with h5py.File(path, "r") as f:  # plain, not SWMR
        assert f["frames/time"].shape == (3,)
    assert status_of(path)["state"] == "interrupted"
    assert "nothing to repair" in cli("repair", path).stderr


def test_reading_a_killed_run_clears_its_marks(tmp_path):
    from sphsim.io.reader import open_run

    path = _synth.block_2d(tmp_path / "k.h5", state="running")
    killed_copy(path)
    with open_run(path) as run:
        assert run.killed and run.n_frames == 3
    with h5py.File(path, "r") as f:
        assert len(f["particles/position"]) > 0


def test_a_killed_run_cut_short_is_refused_at_once(tmp_path, cli):
    path = _synth.block_2d(tmp_path / "k.h5", state="running", n_frames=40)
    killed_copy(path)
    size = path.stat().st_size
    os.truncate(path, size // 2)
    for args in (["export", path, "-q"], ["render", path, "-q"]):
        res = cli(*args)
        assert res.exit_code == 2 and "is truncated" in res.stderr, res.output
    assert not (tmp_path / "k_vtk").exists()


def test_resume_of_a_killed_run_cut_short_is_refused(scene, in_tmp, cli):
    assert cli("run", scene, "--out", "k.h5", "-q", "--set", "time.duration=0.05").exit_code == 0
    killed_copy(in_tmp / "k.h5")
    os.truncate(in_tmp / "k.h5", (in_tmp / "k.h5").stat().st_size * 6 // 10)
    res = cli("run", scene, "--resume", "k.h5", "-q", "--set", "time.duration=0.1")
    assert res.exit_code == 2 and "is truncated" in res.stderr, res.output


# -- resume: one file, one set-up -------------------------------------------------------------


@pytest.fixture
def part(scene, in_tmp, cli):
    """A run of the small scene with --set options, stopped by --max-steps."""
    res = cli("run", scene, "--out", "p.h5", "-q", "--max-steps", "10", "--set", "time.duration=0.01",
              "--set", "eos.sound_speed=25")
    assert res.exit_code == 0, res.output
    return in_tmp / "p.h5"


def test_resume_refuses_a_changed_scene_naming_the_keys(scene, part, cli):
    before = part.read_bytes()
    res = cli("run", scene, "--resume", part, "-q")  # without the --set options
    refused(res, "the scene differs from the run's: eos.sound_speed (25.0 in the file, 20.0 now)")
    assert "time.duration" not in res.stderr.split("only")[0]  # a duration may change
    t = small_scene(2)
    t["block"][0]["hi"] = [0.2, 0.24]  # more particles
    write_scene("bigger.toml", t)
    refused(cli("run", "bigger.toml", "--resume", part, "-q", "--set", "eos.sound_speed=25",
                "--set", "time.duration=0.01"), "block.0.hi")
    assert part.read_bytes() == before


def test_resume_needs_no_scene_and_records_a_longer_duration(part, cli):
    from sphsim.io.reader import open_run

    res = cli("run", "--resume", part, "-q")  # the file's scene and --set options
    assert res.exit_code == 0, res.output
    assert status_of(part)["state"] == "complete"
    with open_run(part) as run:
        assert run.times[-1] == pytest.approx(0.01) and run.parameters["time.duration"] == 0.01
        assert run.overrides == ["time.duration=0.01", "eos.sound_speed=25"]
    res = cli("run", "--resume", part, "-q", "--set", "time.duration=0.02")
    assert res.exit_code == 0, res.output
    with open_run(part) as run:
        assert run.times[-1] == pytest.approx(0.02)
        assert run.parameters["time.duration"] == 0.02 and run.parameters["eos.sound_speed"] == 25
        assert [h["changed"] for h in run.history] == [{}, {"time.duration": [0.01, 0.02]}]
        assert run.history[1]["time"] == pytest.approx(0.01)
        assert run.overrides[-1] == "time.duration=0.02"
