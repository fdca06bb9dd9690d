"""Exporting sphsim runs to VTK files (sphsim/viz/export.py)."""

import os
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
import pyvista as pv
from click.testing import CliRunner

from sphsim.errors import InputError
from sphsim.viz.export import export, export_command
from sphsim.io.reader import open_run

try:
    from . import _synth
except ImportError:  # tests/ is not a package
    import _synth


def invoke(*args):
    # the group's help names: click (>= 8.1.8) caches a command's help option the first time
    # it is built, and one built here with only --help broke test_cli_run's `sphsim export -h`
    return CliRunner().invoke(export_command, [str(a) for a in args],
                              help_option_names=["-h", "--help"])


@pytest.mark.parametrize("fmt", ["vtu", "vtp"])
def test_every_frame_reads_back_with_its_fields(tmp_path, fmt):
    path = _synth.emitter_run(tmp_path / "run.h5")  # 0 particles in frame 0
    result = invoke(path, "--format", fmt, "--out", tmp_path / "vtk", "-q")
    assert result.exit_code == 0, result.output
    with open_run(path) as run:
        for k in range(run.n_frames):
            mesh = pv.read(tmp_path / "vtk" / f"run_{k:05d}.{fmt}")
            assert mesh.n_points == run.counts[k]
            if not mesh.n_points:
                continue
            data = run.frame(k, fields=run.fields)
            np.testing.assert_array_equal(mesh.points, data["position"])
            assert mesh.points.dtype == np.float32
            np.testing.assert_array_equal(mesh["velocity"], data["velocity"])
            np.testing.assert_array_equal(mesh["id"], data["id"])
            assert mesh["density"].shape == (mesh.n_points,)
            assert mesh["pressure"].shape == (mesh.n_points,)
            assert mesh.n_cells == mesh.n_points  # one vertex per particle


def test_pvd_lists_the_frames_with_their_times(tmp_path):
    path = _synth.block_2d(tmp_path / "b.h5", n_frames=4)
    pvd = export(path, out_dir=tmp_path / "out", frames="1..3")
    assert pvd == tmp_path / "out" / "b.pvd"
    entries = ET.parse(pvd).getroot().findall("Collection/DataSet")
    assert [e.get("file") for e in entries] == ["b_00001.vtu", "b_00002.vtu", "b_00003.vtu"]
    np.testing.assert_allclose([float(e.get("timestep")) for e in entries], [0.05, 0.1, 0.15])
    reader = pv.get_reader(pvd)
    np.testing.assert_allclose(reader.time_values, [0.05, 0.1, 0.15])
    reader.set_active_time_value(0.1)
    mesh = reader.read()[0]
    assert mesh.n_points == 25 * 20


def test_2d_runs_get_z_zero_and_3_component_velocity(tmp_path):
    path = _synth.block_2d(tmp_path / "b.h5", precision="float64")
    export(path, fmt="vtp", out_dir=tmp_path / "o", frames="0")
    mesh = pv.read(tmp_path / "o" / "b_00000.vtp")
    assert mesh.points.dtype == np.float64
    assert np.all(mesh.points[:, 2] == 0)
    assert mesh["velocity"].shape == (mesh.n_points, 3)


def test_default_folder_is_next_to_the_input(tmp_path):
    path = _synth.block_2d(tmp_path / "dam.h5", n_frames=1)
    assert export(path) == tmp_path / "dam_vtk" / "dam.pvd"
    assert sorted(os.listdir(tmp_path / "dam_vtk")) == ["dam.pvd", "dam_00000.vtu"]


def test_only_the_stored_fields_are_exported(tmp_path):
    path = _synth.block_2d(tmp_path / "p.h5", fields=("position", "density"), n_frames=1)
    export(path, out_dir=tmp_path / "o")
    mesh = pv.read(tmp_path / "o" / "p_00000.vtu")
    assert set(mesh.point_data.keys()) == {"density"}


def assert_clean_failure(result, words):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sphsim: error: ")
    assert words in lines[0]


def test_bad_input(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("hello")
    assert_clean_failure(invoke(text), "is not an HDF5 file")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    assert_clean_failure(invoke(other), "not written by sphsim")
    run = _synth.block_2d(tmp_path / "b.h5")
    assert_clean_failure(invoke(run, "--frames", "7"), "frame 7 is outside the run")
    assert_clean_failure(invoke(run, "--out", text), "it is a file, not a folder")
    assert sorted(os.listdir(tmp_path)) == ["b.h5", "notes.h5", "other.h5"]
    with pytest.raises(InputError, match="--format"):
        export(run, fmt="obj")


@pytest.mark.parametrize("fmt", ["ply", "obj", "vtp"])
def test_a_surface_per_frame(tmp_path, fmt):
    path = _synth.emitter_run(tmp_path / "e.h5")  # 3D, frame 0 empty, then a growing block
    result = invoke(path, "--surface", "--format", fmt, "-q")
    assert result.exit_code == 0, result.output
    folder = tmp_path / "e_surface"
    with open_run(path) as run:
        for k in range(1, run.n_frames):
            mesh = pv.read(folder / f"e_{k:05d}.{fmt}")
            pos = run.frame(k)["position"]
            assert mesh.n_cells > 0
            # a closed surface around the particles: its box is theirs, padded by about a
            # particle radius at most a few spacings
            lo, hi = np.array(mesh.bounds).reshape(3, 2).T
            assert np.all(lo <= pos.min(0) + 0.05) and np.all(hi >= pos.max(0) - 0.05)
            assert np.all(lo >= pos.min(0) - 0.1) and np.all(hi <= pos.max(0) + 0.1)
        last = pv.read(folder / f"e_{run.n_frames - 1:05d}.{fmt}")
        if fmt != "obj":  # (the volume of the last block: 0.5^3 m^3 of particles)
            assert last.volume == pytest.approx(0.125, rel=0.1)
    names = sorted(os.listdir(folder))
    assert ("e_00000." + fmt in names) == (fmt == "vtp")  # no empty PLY/OBJ for frame 0
    assert ("e.pvd" in names) == (fmt == "vtp")


def test_surface_formats_are_checked(tmp_path):
    path = _synth.block_2d(tmp_path / "b.h5")
    assert_clean_failure(invoke(path, "--format", "ply"), "with --surface for a surface mesh")
    assert_clean_failure(invoke(path, "--surface", "--format", "vtu"), "a surface is written as ply")
