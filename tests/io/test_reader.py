"""The read side of the sphsim HDF5 format (sphsim/io/reader.py)."""

import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sphsim.errors import InputError
from sphsim.io.reader import open_run, parse_frames

try:
    from . import _synth
except ImportError:  # tests/ is not a package
    import _synth


@pytest.fixture(scope="module")
def block3d(tmp_path_factory):
    return _synth.resting_block_3d(tmp_path_factory.mktemp("reader") / "block3d.h5")


def test_metadata_of_a_3d_run(block3d):
    with open_run(block3d) as run:
        assert run.dim == 3
        assert run.n_frames == 3
        np.testing.assert_allclose(run.times, [0.0, 0.05, 0.1])
        assert list(run.steps) == [0, 10, 20]
        assert run.counts.tolist() == [600] * 3
        assert run.fields == ("position", "velocity", "density", "pressure", "id")
        assert run.attrs["format"] == "sphsim" and run.attrs["precision"] == "float32"
        assert run.parameters["gravity.g"] == [0, -9.81, 0]
        assert run.scene_text.startswith("# synthetic")
        assert run.status_state == "complete" and run.finished
        np.testing.assert_array_equal(run.domain_hi, [1.0, 0.6, 0.5])
        assert run.obstacles.shape == (1, 2, 3)
        assert run.particle_radius == pytest.approx(0.025)
        np.testing.assert_array_equal(run.gravity, [0, -9.81, 0])


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_frame_fields_keep_the_stored_dtype(tmp_path, precision):
    path = _synth.block_2d(tmp_path / "b.h5", precision=precision)
    with open_run(path) as run:
        data = run.frame(1, fields=("position", "velocity", "density", "id"))
        n = run.counts[1]
        assert data["position"].shape == (n, 2) and data["position"].dtype == precision
        assert data["velocity"].shape == (n, 2)
        assert data["density"].shape == (n,)
        assert data["id"].dtype == np.int64


def test_frames_follow_offset_and_count(tmp_path):
    path = _synth.emitter_run(tmp_path / "e.h5")
    with open_run(path) as run:
        assert run.counts[0] == 0
        for k in range(run.n_frames):
            assert len(run.frame(k)["position"]) == run.counts[k]
        assert len(run.frame(0)["position"]) == 0


def test_unstable_status(tmp_path):
    with open_run(_synth.unstable_run(tmp_path / "u.h5")) as run:
        assert run.status_state == "unstable"
        assert not run.finished
        assert run.status["failed_frame"] == 2


def test_a_file_left_open_by_a_killed_writer(tmp_path):
    """A SWMR writer killed mid-run leaves the file marked open for writing: still readable."""
    path = _synth.block_2d(tmp_path / "killed.h5", state="running")
    writer = textwrap.dedent(f"""
        import os, h5py
        f = h5py.File({str(path)!r}, "a", libver="latest")
        f.swmr_mode = True
        f["frames/time"][0] = 0.0
        f.flush()
        os._exit(0)  # no close: as if killed
    """)
    subprocess.run([sys.executable, "-c", writer], check=True)
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    with open_run(path) as run:
        assert run.n_frames == 3
        assert run.status_state == "running" and not run.finished
        assert len(run.frame(2)["position"]) == run.counts[2]


def test_frames_without_all_their_rows_are_ignored(tmp_path):
    path = _synth.block_2d(tmp_path / "cut.h5", n_frames=3)
    with h5py.File(path, "a") as f:  # as if the writer died while appending frame 2
        rows = int(f["frames/offset"][2]) + 5
        for name in f["particles"]:
            f["particles"][name].resize(rows, axis=0)
    with open_run(path) as run:
        assert run.n_frames == 2
        assert len(run.times) == 2


def test_a_missing_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        open_run(tmp_path / "nothing.h5")


def test_a_file_that_is_not_hdf5(tmp_path):
    path = tmp_path / "notes.h5"
    path.write_text("hello")
    with pytest.raises(InputError, match="is not an HDF5 file"):
        open_run(path)


def test_an_hdf5_file_sphsim_did_not_write(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = [1, 2, 3]
    with pytest.raises(InputError, match=r"not written by sphsim \(no 'format' attribute\)"):
        open_run(path)


def test_a_newer_format_version(tmp_path):
    path = _synth.block_2d(tmp_path / "v.h5")
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(InputError, match="format_version 99"):
        open_run(path)


def test_a_truncated_file(tmp_path):
    path = _synth.resting_block_3d(tmp_path / "t.h5")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="t.h5"):
        with open_run(path) as run:
            for k in range(run.n_frames):
                run.frame(k, fields=run.fields)


def test_a_field_that_is_not_stored(tmp_path):
    path = _synth.block_2d(tmp_path / "f.h5", fields=("position",))
    with open_run(path) as run, pytest.raises(InputError, match="no 'velocity' field"):
        run.frame(0, fields=("velocity",))


def test_frame_out_of_range(block3d):
    with open_run(block3d) as run, pytest.raises(InputError, match=r"frame 3 is outside the run"):
        run.frame(3)


def test_nearest_frame(block3d):
    with open_run(block3d) as run:
        assert run.nearest_frame(0.06) == 1
        assert run.nearest_frame(9.0) == 2


@pytest.mark.parametrize("spec, expected", [
    (None, list(range(12))),
    ("all", list(range(12))),
    ("3", [3]),
    ("0..10", list(range(11))),
    ("0..11:5", [0, 5, 10]),
    ("1,4,9", [1, 4, 9]),
    ("9..", [9, 10, 11]),
    ("..2", [0, 1, 2]),
    ("0..2,1..3", [0, 1, 2, 3]),
])
def test_parse_frames(spec, expected):
    assert parse_frames(spec, 12) == expected


def test_parse_frames_out_of_range_message():
    with pytest.raises(InputError) as e:
        parse_frames("40", 12)
    assert str(e.value) == "frame 40 is outside the run: it has 12 frames (0..11)"
    with pytest.raises(InputError) as e:
        parse_frames("40..50", 12)
    assert str(e.value) == "frame range '40..50' selects no frame: the run has 12 frames (0..11)"


def test_ranges_are_cut_to_the_run_like_slices():
    # docs/render.md's --frames 0..100:5 on the README's run of 76 frames
    assert parse_frames("0..100:5", 76) == list(range(0, 76, 5))
    assert parse_frames("70..", 76) == list(range(70, 76))


@pytest.mark.parametrize("spec", ["a..b", "1..2:0", "1-3", "1..2..3", "-1"])
def test_parse_frames_bad_syntax(spec):
    with pytest.raises(InputError, match="cannot read frame selection"):
        parse_frames(spec, 12)


def test_parse_frames_empty_range():
    with pytest.raises(InputError, match="is empty"):
        parse_frames("5..2", 12)


@given(n=st.integers(1, 200), a=st.integers(0, 250), b=st.integers(0, 250), step=st.integers(1, 9))
def test_parse_frames_ranges_stay_inside_the_run(n, a, b, step):
    spec = f"{a}..{b}:{step}"
    if a >= n or a > b:
        with pytest.raises(InputError):
            parse_frames(spec, n)
    else:
        assert parse_frames(spec, n) == list(range(n))[a:b + 1:step]


def test_select_frames_every(block3d):
    with open_run(block3d) as run:
        assert run.select_frames("all", every=2) == [0, 2]
        with pytest.raises(InputError, match="--every"):
            run.select_frames(None, every=0)


# -- damaged and foreign files (issue 21) --------------------------------------------------


@pytest.mark.parametrize("name, value", [("position", np.zeros(100, np.float32)),
                                         ("position", np.array([b"ab"] * 100)),
                                         ("velocity", np.zeros((100, 3), np.float32)),
                                         ("id", np.zeros(100, np.float32))])
def test_a_particle_dataset_of_the_wrong_shape_or_kind(tmp_path, name, value):
    path = _synth.block_2d(tmp_path / "b.h5")
    with h5py.File(path, "a") as f:
        del f[f"particles/{name}"]
        f[f"particles/{name}"] = value
    with pytest.raises(InputError, match=rf"/particles/{name} holds .* not \(rows"):
        open_run(path)


@pytest.mark.parametrize("column, k, value, words", [
    ("time", 1, np.nan, "(time nan,"), ("time", 2, -1.0, "frame"), ("count", 1, -5, "count -5"),
    ("offset", 2, 2**62, "offset"), ("count", 0, 2**50, "count")])
def test_a_damaged_frame_table_names_its_bad_frames(tmp_path, column, k, value, words):
    path = _synth.block_2d(tmp_path / "b.h5", n_frames=3)
    with h5py.File(path, "a") as f:
        f[f"frames/{column}"][k] = value
    with pytest.raises(InputError, match="its frame table") as e:
        open_run(path)
    assert words in str(e.value) and f"{k} (time" in str(e.value)


def test_external_links_and_virtual_datasets_are_refused(tmp_path):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.zeros((10, 2), np.float32)
    path = _synth.block_2d(tmp_path / "link.h5")
    with h5py.File(path, "a") as f:
        f["particles/extra"] = h5py.ExternalLink(str(other), "/x")
    with pytest.raises(InputError, match="external link to"):
        open_run(path)
    path = _synth.block_2d(tmp_path / "vds.h5")
    with h5py.File(path, "a") as f:
        layout = h5py.VirtualLayout(shape=(10, 2), dtype="f4")
        layout[:] = h5py.VirtualSource(str(other), "x", shape=(10, 2))
        f.create_virtual_dataset("extra", layout)
    with pytest.raises(InputError, match="stored in other files"):
        open_run(path)


def test_a_frame_has_every_stored_field_by_default_and_rows_in_id_order_on_request(tmp_path):
    frames = []
    rng = np.random.default_rng(1)
    base = _synth.lattice([0, 0], [0.5, 0.5], 0.05)
    for k in range(3):  # rows shuffled differently in each frame, as the solver sorts them
        order = rng.permutation(len(base))
        frames.append({"position": base[order] + 0.01 * k, "id": order.astype(np.int64)})
    path = _synth.write_run(tmp_path / "s.h5", frames, dim=2, spacing=0.05)
    with open_run(path) as run:
        assert set(run.frame(0)) == set(run.fields) == {"position", "velocity", "density",
                                                        "pressure", "id"}
        stored = run.frame(1)
        assert not np.array_equal(stored["id"], np.arange(len(base)))
        by_id = run.frame(1, order="id")
        np.testing.assert_array_equal(by_id["id"], np.arange(len(base)))
        np.testing.assert_allclose(by_id["position"], base + 0.01, rtol=1e-6)
        assert set(run.frame(2, fields=("position",), order="id")) == {"position"}
        track = run.trajectory([7, 3])  # (frames, particles, dim)
        assert track.shape == (3, 2, 2)
        np.testing.assert_allclose(track[:, 0], [base[7] + 0.01 * k for k in range(3)], rtol=1e-6)
        assert run.trajectory(3).shape == (3, 2)
        assert np.isnan(run.trajectory([10**6])).all()  # not in any frame
