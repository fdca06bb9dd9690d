"""The XDMF sidecar of a run file (out.xmf beside out.h5): ParaView opens the particles as a
time series through it (docs/output-format.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_xdmf(path: Path, dim: int, fields, precision: str, times, offsets, counts) -> None:
    """An XDMF sidecar (out.xmf) so ParaView opens the particles as a time series."""
    prec = np.dtype(precision).itemsize
    name = path.name
    total = int(offsets[-1] + counts[-1]) if len(times) else 0
    grids = []
    for t, off, cnt in zip(times, offsets, counts):
        def hs(ds, comps):
            if comps == 1:
                start, stride, cnt_, full = f"{off}", "1", f"{cnt}", f"{total}"
            else:
                start, stride, cnt_, full = f"{off} 0", "1 1", f"{cnt} {comps}", f"{total} {comps}"
            return (f'<DataItem ItemType="HyperSlab" Dimensions="{cnt_}">'
                    f'<DataItem Dimensions="3 {len(start.split())}" Format="XML">{start} {stride} '
                    f'{cnt_}</DataItem><DataItem Dimensions="{full}" NumberType="Float" '
                    f'Precision="{prec}" Format="HDF">{name}:/particles/{ds}</DataItem></DataItem>')
        geo = "XY" if dim == 2 else "XYZ"
        attrs = ""
        for fld in fields:
            if fld in ("position", "id"):
                continue
            kind = "Vector" if fld == "velocity" else "Scalar"
            comps = dim if fld == "velocity" else 1
            attrs += (f'<Attribute Name="{fld}" AttributeType="{kind}" Center="Node">'
                      f'{hs(fld, comps)}</Attribute>')
        grids.append(f'<Grid Name="frame" GridType="Uniform"><Time Value="{t:.9g}"/>'
                     f'<Topology TopologyType="Polyvertex" NumberOfElements="{cnt}"/>'
                     f'<Geometry GeometryType="{geo}">{hs("position", dim)}</Geometry>{attrs}</Grid>')
    text = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0"><Domain>'
            '<Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n'
            + "\n".join(grids) + "\n</Grid></Domain></Xdmf>\n")
    try:
        path.with_suffix(".xmf").write_text(text)
    except OSError:
        pass  # the sidecar is a convenience; the HDF5 file is the record
