"""Export a sphsim run to VTK files for ParaView (and other VTK readers).

    sphsim export out.h5                       # out_vtk/out_00000.vtu ... + out_vtk/out.pvd
    sphsim export out.h5 --format vtp --out vtk/ --frames 0..100:10
    sphsim export out.h5 --surface --format ply   # out_surface/out_00000.ply ... (Blender)

One file per frame: a point cloud (one vertex cell per particle) with the
stored fields as point data: velocity (3 components, m/s; z = 0 in 2D),
density (kg/m^dim), pressure (Pa), id. Positions are 3D (z = 0 in 2D), in
m. The .pvd collection lists the files with their scene times (s), so
ParaView plays the run with the right time values.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import click
import numpy as np

from ..errors import InputError
from ..io.reader import Run, open_run
from ..console import HELP, friendly, note, progress_bar, require
from ..io.files import check_folder, check_target, kind_of, write_atomically

FORMATS = ("vtu", "vtp")  # point clouds
SURFACE_FORMATS = ("ply", "obj", "vtp")  # surfaces (--surface), for Blender and ParaView


def frame_dataset(run: Run, k: int, fmt: str = "vtu"):
    """Frame k as a pyvista UnstructuredGrid (vtu) or PolyData (vtp) of vertices."""
    import pyvista as pv

    data = run.frame(k, fields=run.fields)
    n = len(data["position"])
    points = _as_3d(data["position"])
    if fmt == "vtp":
        mesh = pv.PolyData(points) if n else pv.PolyData()
    else:
        cells = np.column_stack([np.ones(n, np.int64), np.arange(n, dtype=np.int64)]).ravel()
        mesh = pv.UnstructuredGrid(cells, np.full(n, pv.CellType.VERTEX, np.uint8), points)
    for name in ("velocity", "density", "pressure", "id"):
        if name in data and n:
            mesh.point_data[name] = _as_3d(data[name]) if name == "velocity" else data[name]
    if "velocity" in mesh.point_data:
        mesh.set_active_vectors("velocity")
    return mesh


def _as_3d(vectors: np.ndarray) -> np.ndarray:
    """(n, 2) or (n, 3) -> (n, 3), padding z with zeros (same dtype)."""
    if vectors.shape[1] == 3:
        return np.ascontiguousarray(vectors)
    padded = np.zeros((len(vectors), 3), dtype=vectors.dtype)
    padded[:, : vectors.shape[1]] = vectors
    return padded


def pvd_text(entries) -> str:
    """A ParaView .pvd collection for [(time s, relative file name), ...]."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    lines += [f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(name)}/>'
              for t, name in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    return "\n".join(lines)


def export(path, fmt="vtu", out_dir=None, frames=None, every=1, progress=False,
           overwrite: bool = False, surface: bool = False) -> Path:
    """Write frames of the run at path as VTK files plus a .pvd; return the .pvd path.

    fmt: "vtu" (unstructured grid) or "vtp" (polydata); out_dir: folder,
    default <stem>_vtk next to the input; frames: a selection such as
    "0..100:5" (see reader.parse_frames) or None for all; every: keep every
    N-th selected frame; overwrite: replace files an earlier export left there (the
    rule of files.check_target, as `sphsim run` has it); surface: write the fluid's
    surface per frame instead (fmt ply, obj or vtp; default folder <stem>_surface; the
    mesh of `sphsim render --surface`, viz.surface.surface_mesh, in m). Returns the .pvd
    path (vtu, vtp) or the folder (ply, obj: Blender imports them one by one).
    """
    if surface:
        if fmt not in SURFACE_FORMATS:
            raise InputError(f"--surface --format {fmt}: a surface is written as "
                             f"{', '.join(SURFACE_FORMATS)}")
    elif fmt not in FORMATS:
        raise InputError(f"--format {fmt!r}: use one of {', '.join(FORMATS)}"
                         + (" (with --surface for a surface mesh)" if fmt in SURFACE_FORMATS else ""))
    require("pyvista", "render", "sphsim export")
    with open_run(path) as run:
        selected = run.select_frames(frames, every)
        if not selected:
            raise InputError(f"{run.path} has no complete frames to export")
        default = run.path.with_name(f"{run.path.stem}_{'surface' if surface else 'vtk'}")
        folder = Path(out_dir) if out_dir is not None else default
        names = [f"{run.path.stem}_{k:05d}.{fmt}" for k in selected]
        pvd = folder / f"{run.path.stem}.pvd"
        if surface and fmt != "vtp":
            pvd = None  # (a .pvd lists VTK XML files only)
        if surface:
            # (pyvista loads only for an export with --surface)
            from .surface import surface_mesh
        made = kind_of(folder) is None
        if not made:
            check_folder(folder)  # (says so when it is a file, not a folder)
        for target in ([pvd] if pvd else []) + [folder / name for name in names]:
            check_target(target, overwrite, "export: output")
        check_folder(folder)
        if progress and not run.finished:
            note(f"the run's status is '{run.status_state}'; exporting the "
                 f"{run.n_frames} complete frames it has")
        entries, empty = [], []
        try:
            for k, name in zip(progress_bar(selected, enabled=progress and len(selected) > 1,
                                            desc="export"), names):
                if surface:
                    pos = run.frame(k, fields=("position",))["position"]
                    pos = pos[np.all(np.isfinite(pos), axis=1)]
                    mesh = surface_mesh(pos, run.particle_radius, run.smoothing_length, run.dim,
                                        volume=run.particle_volume)
                    if mesh.n_points == 0 and fmt != "vtp":
                        empty.append(k)  # (PLY and OBJ hold no empty mesh)
                        continue
                else:
                    mesh = frame_dataset(run, k, fmt)
                binary = fmt != "obj"
                write_atomically(folder / name,
                                 lambda tmp: mesh.save(tmp, binary=binary) if binary else mesh.save(tmp))
                entries.append((float(run.times[k]), name))
            if pvd:
                write_atomically(pvd, lambda tmp: Path(tmp).write_text(pvd_text(entries)))
            if empty and progress:
                note(f"frames {', '.join(map(str, empty))} hold no fluid: no surface file for them")
        except BaseException:
            if made and folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()  # (a folder this export made, left empty: nothing was written)
            raise
    return pvd if pvd else folder


@click.command("export", context_settings=HELP)
@click.argument("path")
@click.option("--format", "fmt", type=click.Choice(FORMATS + ("ply", "obj")), default=None,
              help="points: vtu (unstructured grid, the default) or vtp (polydata); "
                   "with --surface: ply (the default), obj or vtp")
@click.option("--surface", is_flag=True, help="the fluid's surface per frame (a triangle mesh, "
              "as `sphsim render --surface` draws it) instead of the particles")
@click.option("--out", "-o", "out_dir", metavar="DIR", help="output folder [default: <input stem>_vtk]")
@click.option("--frames", metavar="SEL", help="frames to export: all, 7, 0..10, 0..100:5, 20.., 1,4,9 [all]")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              metavar="N", help="keep every N-th selected frame")
@click.option("--overwrite", is_flag=True, help="replace files an earlier export wrote")
@click.option("--quiet", "-q", is_flag=True, help="no progress bar or notes")
@friendly
def export_command(path, fmt, surface, out_dir, frames, every, overwrite, quiet):
    """Export a sphsim output file to VTK files (one per frame) and a ParaView .pvd, or with
    --surface the fluid's surface per frame as PLY or OBJ (Blender) or VTP (ParaView)."""
    fmt = fmt or ("ply" if surface else "vtu")
    pvd = export(path, fmt=fmt, out_dir=out_dir, frames=frames, every=every, progress=not quiet,
                 overwrite=overwrite, surface=surface)
    if not quiet:
        click.echo(f"sphsim: wrote {pvd} and its frames", err=True)


if __name__ == "__main__":
    export_command()
