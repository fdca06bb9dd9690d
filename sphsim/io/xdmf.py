"""The XDMF sidecar of a run file (out.xmf beside out.h5): ParaView and VTK's
vtkXdmfReader open the particles as a time series through it (docs/output-format.md,
"The XDMF sidecar"). Each frame is a Polyvertex grid whose arrays are hyperslabs (rows
offset..offset+count) of the /particles datasets."""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr, escape

import numpy as np

from .files import write_atomically

SIDECAR_SUFFIX = ".xmf"


def sidecar_path(path: Path) -> Path:
    """The sidecar's path: the run file's with .xmf for its suffix (noext -> noext.xmf)."""
    return path.with_suffix(SIDECAR_SUFFIX)


def xdmf_text(path: Path, dim: int, fields, precision: str, times, offsets, counts,
              name: str = "") -> str:
    """The sidecar's text for frames (times s, row offsets, row counts)."""
    prec = np.dtype(precision).itemsize
    ref = escape(f"{path.name}:/particles/")
    total = int(offsets[-1] + counts[-1]) if len(times) else 0
    grids = []
    for t, off, cnt in zip(times, offsets, counts):
        off, cnt = int(off), int(cnt)

        def hs(ds, comps, number="Float", size=prec):
            if comps == 1:
                start, stride, cnt_, full = f"{off}", "1", f"{cnt}", f"{total}"
            else:
                start, stride, cnt_, full = f"{off} 0", "1 1", f"{cnt} {comps}", f"{total} {comps}"
            return (f'<DataItem ItemType="HyperSlab" Dimensions="{cnt_}">'
                    f'<DataItem Dimensions="3 {len(start.split())}" Format="XML">{start} {stride} '
                    f'{cnt_}</DataItem><DataItem Dimensions="{full}" NumberType="{number}" '
                    f'Precision="{size}" Format="HDF">{ref}{ds}</DataItem></DataItem>')
        geo = "XY" if dim == 2 else "XYZ"
        attrs = ""
        for fld in fields:
            if fld == "position":
                continue
            kind = "Vector" if fld == "velocity" else "Scalar"
            comps = dim if fld == "velocity" else 1
            item = hs(fld, comps, "Int", 8) if fld == "id" else hs(fld, comps)
            attrs += f'<Attribute Name="{fld}" AttributeType="{kind}" Center="Node">{item}</Attribute>'
        grids.append(f'<Grid Name="frame" GridType="Uniform"><Time Value="{float(t):.9g}"/>'
                     f'<Topology TopologyType="Polyvertex" NumberOfElements="{cnt}"/>'
                     f'<Geometry GeometryType="{geo}">{hs("position", dim)}</Geometry>{attrs}</Grid>')
    # XML cannot hold control characters even escaped: they are written as \xNN
    name = "".join(c if c.isprintable() else f"\\x{ord(c):02x}" for c in name)
    info = f'<Information Name="scene" Value={quoteattr(name)}/>' if name else ""
    return ('<?xml version="1.0" ?>\n<Xdmf Version="3.0"><Domain>'
            f'<Grid Name="particles" GridType="Collection" CollectionType="Temporal">{info}\n'
            + "\n".join(grids) + "\n</Grid></Domain></Xdmf>\n")


def write_xdmf(path: Path, dim: int, fields, precision: str, times, offsets, counts,
               name: str = "") -> None:
    """Write the sidecar beside path, atomically (a link in its place is replaced, never
    followed). A failure is ignored: the sidecar is a convenience, the HDF5 file the record."""
    text = xdmf_text(path, dim, fields, precision, times, offsets, counts, name)
    try:
        write_atomically(sidecar_path(path), lambda tmp: Path(tmp).write_text(text))
    except OSError:
        pass
