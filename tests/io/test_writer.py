"""The HDF5 output (docs/output-format.md): layout, attributes, frames, options, and
--resume of a run stopped by --max-steps, bit for bit. (Runs stopped by signals and
kills are in test_cli_run.py.)"""

from __future__ import annotations

import datetime
import json
import re

import h5py
import numpy as np
import pytest

from conftest import assert_same_frames, read_frames, small_scene, status_of, toml_text, write_scene
from sphsim import __version__
from sphsim.scene.particles import block_positions, initial_particles
from sphsim.io.reader import open_run
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("one_thread")


def ok(res):
    assert res.exit_code == 0, f"exit {res.exit_code}\n{res.output}\n{res.exception!r}"
    return res


@pytest.fixture(scope="module")
def complete_run(tmp_path_factory):
    """(folder, scene path, output path) of the small 2D scene run to the end."""
    from click.testing import CliRunner

    from sphsim.cli import cli

    d = tmp_path_factory.mktemp("out")
    scene = write_scene(d / "s.toml", small_scene(2))
    res = CliRunner().invoke(cli, ["run", str(scene), "--out", str(d / "ref.h5"), "--threads", "1", "-q"],
                             prog_name="sphsim")
    assert res.exit_code == 0, res.output
    return d, scene, d / "ref.h5"


def test_layout_and_attributes(complete_run):
    d, scene_path, out = complete_run
    sc = parse_scene(scene_path.read_text(), str(scene_path))
    with h5py.File(out, "r") as f:
        a = f.attrs
        assert a["format"] == "sphsim" and a["format_version"] == 1 and a["dim"] == 2
        assert a["precision"] == "float32" and a["sim_precision"] == "float64"
        assert a["particle_radius"] == pytest.approx(0.01) and a["spacing"] == pytest.approx(0.02)
        assert a["smoothing_length"] == pytest.approx(0.05)
        assert a["mass"] == pytest.approx(sc["fluid.mass"], rel=1e-15)
        assert a["rest_density"] == 1000.0
        assert a["sphsim_version"] == __version__
        for k in ("numba_version", "numpy_version", "h5py_version", "python_version", "cpu"):
            assert isinstance(a[k], str) and a[k], k
        assert a["threads"] == 1
        created = datetime.datetime.fromisoformat(a["created"])
        assert created.tzinfo is not None
        assert f["scene"][()].decode() == scene_path.read_text()
        assert json.loads(f["parameters"][()]) == json.loads(json.dumps(sc.resolved()))
        st = json.loads(bytes(f["status"][()]).decode())
        assert f["status"].dtype == np.dtype("S1024")
        assert st == {"state": "complete", "message": "", "step": st["step"], "time": pytest.approx(0.02),
                      "failed_frame": -1}
        assert f["domain/lo"].dtype == np.float64 and list(f["domain/lo"][()]) == [0.0, 0.0]
        assert list(f["domain/hi"][()]) == [0.4, 0.3]
        assert f["obstacles"].shape == (0, 2, 2) and f["obstacles"].dtype == np.float64
        fr = f["frames"]
        F = fr["time"].shape[0]
        assert F == 5  # t = 0, 0.005, ..., 0.02
        for name, dt in (("time", "f8"), ("step", "i8"), ("wall", "f8"), ("offset", "i8"), ("count", "i8")):
            assert fr[name].shape == (F,) and fr[name].dtype == np.dtype(dt), name
        # adaptive steps land on the frame times (to the rounding of the summed steps)
        np.testing.assert_allclose(fr["time"][()], np.arange(F) * 0.005, rtol=0, atol=1e-12)
        steps = fr["step"][()]
        assert steps[0] == 0 and np.all(np.diff(steps) > 0) and steps[-1] == st["step"]
        assert np.all(np.diff(fr["wall"][()]) >= 0)
        counts, offs = fr["count"][()], fr["offset"][()]
        assert np.all(counts == 100)
        assert np.array_equal(offs, np.concatenate([[0], np.cumsum(counts)[:-1]]))
        rows = int(offs[-1] + counts[-1])
        p = f["particles"]
        assert set(p) == {"position", "velocity", "density", "pressure", "id"}
        assert p["position"].shape == (rows, 2) and p["velocity"].shape == (rows, 2)
        for name in ("position", "velocity", "density", "pressure"):
            assert p[name].dtype == np.float32, name
            assert p[name].compression == "gzip"
        assert p["density"].shape == p["pressure"].shape == p["id"].shape == (rows,)
        assert p["id"].dtype == np.int64
    with open_run(out) as run:
        assert run.finished and run.n_frames == 5


def test_frame_0_is_the_initial_state(complete_run):
    d, scene_path, out = complete_run
    sc = parse_scene(scene_path.read_text(), str(scene_path))
    f0 = read_frames(out)[0]
    order = np.argsort(f0["id"])
    assert np.array_equal(f0["id"][order], np.arange(100))
    # ids follow the block lattice (compressed to its hydrostatic start: the block rests on
    # the floor)
    lattice = initial_particles(sc)[0].T
    assert np.allclose(lattice, block_positions([0.0, 0.0], [0.2, 0.2], 0.02).T, atol=1e-3)
    assert np.array_equal(f0["position"][order], lattice.astype(np.float32))
    assert np.all(f0["velocity"] == 0)
    # the density and pressure of the initial state, as the solver computes them
    sim = Simulation(sc)
    sim.stepper.neighbour_pass()
    by_id = np.argsort(sim.field("id"))
    assert np.array_equal(f0["density"][order], sim.field("density")[by_id].astype(np.float32))
    rho = sim.field("density")[by_id]
    tait = np.maximum(1000.0 * 20.0**2 / 7 * ((rho / 1000.0) ** 7 - 1), 0.0)
    np.testing.assert_allclose(f0["pressure"][order], tait.astype(np.float32), rtol=1e-5, atol=1e-3)
    assert f0["pressure"].max() > 0  # not a trivially zero field


def test_every_frame_holds_every_particle_once(complete_run):
    for fr in read_frames(complete_run[2]):
        assert np.array_equal(np.sort(fr["id"]), np.arange(100))
        assert np.all(np.isfinite(fr["position"]))
        x = fr["position"]
        assert np.all(x >= 0) and np.all(x[:, 0] <= 0.4) and np.all(x[:, 1] <= 0.3)


def test_xdmf_sidecar_lists_every_frame(complete_run):
    d, _, out = complete_run
    text = out.with_suffix(".xmf").read_text()
    times = [float(t) for t in re.findall(r'<Time Value="([^"]+)"/>', text)]
    np.testing.assert_allclose(times, np.arange(5) * 0.005, atol=1e-9)
    assert text.count('<Grid Name="frame"') == 5
    assert f"{out.name}:/particles/position" in text and f"{out.name}:/particles/velocity" in text


@pytest.mark.parametrize("compression", ["lzf", "none"])
def test_output_options(compression, in_tmp, cli):
    write_scene("s.toml", small_scene(2))
    ok(cli("run", "s.toml", "--max-steps", "3", "-q", "--set", 'output.fields=["density"]',
           "--set", "output.precision=float64", "--set", f"output.compression={compression}"))
    with h5py.File("small.h5", "r") as f:
        assert set(f["particles"]) == {"position", "density"}  # position is always written
        assert f["particles/position"].dtype == np.float64
        assert f["particles/density"].compression == (None if compression == "none" else "lzf")
        assert f.attrs["precision"] == "float64"
    fr = read_frames("small.h5")
    assert fr[0]["position"].shape == (100, 2)


def test_resume_after_max_steps_continues_bit_for_bit(complete_run, in_tmp, cli):
    _, scene, ref = complete_run
    want = read_frames(ref)
    ok(cli("run", str(scene), "--out", "part.h5", "--max-steps", "0", "-q"))
    st = status_of("part.h5")
    assert st["state"] == "interrupted" and st["step"] == 0 and "--max-steps" in st["message"]
    assert len(read_frames("part.h5")) == 1
    # a resume starts from the last frame's checkpoint, so each piece must span more
    # steps than a frame interval (about 16 here) to make progress
    per_frame = max(np.diff([fr["step"] for fr in want]))
    hops = 0
    while status_of("part.h5")["state"] != "complete":
        ok(cli("run", str(scene), "--resume", "part.h5", "--max-steps", str(per_frame + 5), "-q"))
        hops += 1
        assert hops < 20
        got = read_frames("part.h5")
        assert_same_frames(got, want[: len(got)])
    assert hops > 2  # it really went in pieces
    assert_same_frames(read_frames("part.h5"), want)
    # resuming a complete run changes nothing
    before = read_frames("part.h5")
    ok(cli("run", str(scene), "--resume", "part.h5", "-q"))
    assert_same_frames(read_frames("part.h5"), before)
    assert status_of("part.h5")["state"] == "complete"
    text = (in_tmp / "part.xmf").read_text()
    assert text.count('<Grid Name="frame"') == len(want)


def test_resume_of_a_complete_run_says_there_is_nothing_to_run(complete_run, in_tmp, cli):
    _, scene, ref = complete_run
    (in_tmp / "copy.h5").write_bytes(ref.read_bytes())
    res = cli("run", str(scene), "--resume", "copy.h5")
    assert res.exit_code == 0, res.output
    assert "nothing to run: copy.h5 already reached" in res.stderr
    assert "--set time.duration" in res.stderr
    assert_same_frames(read_frames("copy.h5"), read_frames(ref))  # left as it was


def test_resume_refuses_a_file_of_another_scene(complete_run, in_tmp, cli):
    _, scene, ref = complete_run
    (in_tmp / "copy.h5").write_bytes(ref.read_bytes())
    write_scene("s3.toml", small_scene(3))
    res = cli("run", "s3.toml", "--resume", "copy.h5", "-q")
    assert res.exit_code == 2 and "is a 2D run but the scene is 3D" in res.stderr
    res = cli("run", str(scene), "--resume", "copy.h5", "-q", "--set", "scene.precision=float32")
    assert res.exit_code == 2 and "float64" in res.stderr
    t = small_scene(2)
    t["emitter"] = [{"position": [0.3, 0.2], "direction": [1.0, 0.0], "speed": 1.0, "radius": 0.03}]
    write_scene("e.toml", t)
    res = cli("run", "e.toml", "--resume", "copy.h5", "-q")
    assert res.exit_code == 2 and "the scene differs from the run's: emitter.0." in res.stderr
    with h5py.File(in_tmp / "other.h5", "w") as f:
        f["x"] = 1
    res = cli("run", str(scene), "--resume", "other.h5", "-q")
    assert res.exit_code == 2 and "not written by sphsim" in res.stderr
    assert "Traceback" not in res.output
    assert_same_frames(read_frames("copy.h5"), read_frames(ref))  # left as it was


def test_the_python_api_writes_the_same_file(complete_run, tmp_path):
    # Simulation + Writer used directly give the frames the command line gives
    from sphsim.io.writer import Writer

    _, scene_path, ref = complete_run
    sim = Simulation(parse_scene(scene_path.read_text(), str(scene_path)))
    w = Writer.create(tmp_path / "api.h5", sim)
    sim.run(w)
    w.close("complete", "", sim)
    assert_same_frames(read_frames(tmp_path / "api.h5"), read_frames(ref))


# -- whole chunks compressed by sphsim (output.Writer, deflate_chunks) ----------------------------

def _wide_scene():
    t = small_scene(2)
    t["domain"]["hi"] = [0.8, 0.4]
    t["block"] = [{"lo": [0.0, 0.0], "hi": [0.8, 0.16]}]  # 40 x 8 = 320 particles
    return t


def _run_to(path, tables):
    from sphsim.io.writer import Writer

    sim = Simulation(parse_scene(toml_text(tables), "wide.toml"))
    w = Writer.create(path, sim)
    sim.run(w)
    w.close("complete", "", sim)
    return read_frames(path)


@pytest.mark.parametrize("emitter", [False, True])
def test_frames_read_back_exactly_whether_or_not_they_fill_whole_chunks(tmp_path, emitter):
    from sphsim.io import writer as output

    t = _wide_scene()
    if emitter:  # the count changes: frames no longer fill whole chunks
        t["domain"]["hi"] = [0.8, 0.6]
        t["emitter"] = [{"position": [0.4, 0.4], "direction": [0.0, -1.0], "speed": 1.0,
                         "radius": 0.03}]
    got = _run_to(tmp_path / "gz.h5", t)
    t["output"]["compression"] = "none"
    assert_same_frames(got, _run_to(tmp_path / "raw.h5", t))
    counts = [len(fr["id"]) for fr in got]
    assert len(got) >= 4 and counts[0] == 320
    assert (len(set(counts)) > 1) == emitter
    with h5py.File(tmp_path / "gz.h5", "r") as f:
        for name in ("position", "velocity", "density", "pressure", "id"):
            ds = f[f"particles/{name}"]
            assert ds.compression == "gzip" and ds.shuffle and ds.chunks[0] == 320
            # the first frame fills chunk 0 and was written precompressed: its stored
            # bytes are sphsim's own
            mask, stored = ds.id.read_direct_chunk((0,) * ds.ndim)
            mine = output.deflate_chunks(ds[:320], 320, output._deflate(int(ds.compression_opts)))
            assert mask == 0 and stored == mine[0], name


def test_without_isal_the_chunks_are_zlib_streams(tmp_path, monkeypatch):
    import sys
    import zlib

    from sphsim.io import writer as output

    monkeypatch.setitem(sys.modules, "isal", None)  # import isal fails
    z = output._deflate(1)
    data = np.arange(640, dtype=np.float32).reshape(320, 2)
    (chunk,) = output.deflate_chunks(data, 320, z)
    assert chunk == zlib.compress(np.ascontiguousarray(data.view(np.uint8).reshape(-1, 4).T).tobytes(), 1)
    t = _wide_scene()
    got = _run_to(tmp_path / "z.h5", t)
    t["output"]["compression"] = "none"
    assert_same_frames(got, _run_to(tmp_path / "raw.h5", t))


@pytest.mark.parametrize("n", [1, 255, 256, 65536, 65537, 99846, 998752, 131072, 2 ** 17 + 1])
def test_chunk_rows_divide_the_count_where_they_can(n):
    from sphsim.io.writer import chunk_rows

    rows = chunk_rows(n)
    if n <= 65536:
        assert rows == max(n, 256)
    elif any(n % m == 0 and 8192 <= n // m <= 65536 for m in range(2, n // 8192 + 1)):
        assert n % rows == 0 and 8192 <= rows <= 65536
    else:
        assert rows == 65536
