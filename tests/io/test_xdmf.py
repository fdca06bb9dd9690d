"""The XDMF sidecar (sphsim/io/xdmf.py) read by VTK's own vtkXdmfReader, the reader
ParaView uses: every frame and every array equal to the HDF5 data. The HDF5 file is
written with libver (v110, v114), which VTK's HDF5 reads (with 'latest' under HDF5 2.0
it listed the steps and returned garbage: 'bad version number for layout message')."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import read_frames, small_scene, write_scene

try:
    from . import _synth
except ImportError:  # tests/ is not a package
    import _synth

vtk = pytest.importorskip("vtkmodules.vtkIOXdmf2")

pytestmark = pytest.mark.usefixtures("one_thread")


def vtk_frames(xmf):
    """[(time, {name: array})] of every time step vtkXdmfReader reads from xmf."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline as S

    reader = vtk.vtkXdmfReader()
    reader.SetFileName(str(xmf))
    reader.UpdateInformation()
    times = reader.GetOutputInformation(0).Get(S.TIME_STEPS()) or (0.0,)
    out = []
    for t in times:
        reader.UpdateTimeStep(t)
        grid = reader.GetOutputDataObject(0)
        arrays = {"position": vtk_to_numpy(grid.GetPoints().GetData()) if grid.GetPoints() else
                  np.zeros((0, 3))}
        pd = grid.GetPointData()
        for i in range(pd.GetNumberOfArrays()):
            arrays[pd.GetArrayName(i)] = vtk_to_numpy(pd.GetArray(i))
        out.append((t, arrays))
    return out


def assert_same(got, want, dim):
    assert len(got) == len(want)
    for (t, arrays), fr in zip(got, want):
        assert t == pytest.approx(fr["time"], abs=1e-9)
        assert set(arrays) == set(k for k in fr if k not in ("time", "step"))
        for name, value in fr.items():
            if name in ("time", "step"):
                continue
            a = arrays[name]
            if name in ("position", "velocity"):
                assert a.shape == (len(value), 3)
                assert np.all(a[:, dim:] == 0) if dim == 2 else True
                a = a[:, :dim]
            assert a.dtype == value.dtype, name
            np.testing.assert_array_equal(a, value, err_msg=name)


@pytest.mark.parametrize("libver", [None, pytest.param("latest", marks=pytest.mark.xfail(
    reason="HDF5 2.0's newest format ('latest'): VTK's HDF5 reads garbage", strict=True))])
def test_vtk_reads_every_array_of_a_run_through_its_sidecar(in_tmp, cli, libver, monkeypatch):
    import h5py

    import sphsim.io.writer as writer

    if libver is not None:
        if h5py.version.hdf5_version_tuple < (2, 0):
            pytest.skip("an HDF5 before 2.0 writes what VTK reads even as 'latest'")
        monkeypatch.setattr(writer, "LIBVER", libver)
    write_scene("s.toml", small_scene(2))
    res = cli("run", "s.toml", "-q")
    assert res.exit_code == 0, res.output
    want = read_frames("small.h5")
    assert len(want) == 5
    assert_same(vtk_frames(in_tmp / "small.xmf"), want, 2)


def test_vtk_reads_a_3d_run_whose_particle_count_changes(tmp_path):
    from sphsim.io.reader import open_run
    from sphsim.io.xdmf import write_xdmf

    path = _synth.emitter_run(tmp_path / "e.h5")
    with open_run(path) as run:
        counts = run.counts
        write_xdmf(path, 3, run.fields, "float32", run.times, run.offsets, run.counts)
    assert len(set(counts.tolist())) > 2  # the count changes (an emitter)
    got = vtk_frames(path.with_suffix(".xmf"))
    want = read_frames(path)
    assert_same(got[1:], want[1:], 3)  # (frame 0 has no particles: VTK gives no points)
    assert got[0][1]["position"].shape[0] == 0
