"""The fluid surface of particles: a volume-fraction field splatted on a grid and
contoured at one half. Render draws it (`render --surface`); export writes it
(`export --surface`)."""

from __future__ import annotations

import numpy as np

from ..jit import jit

MAX_SURFACE_CELLS = {2: 4_000_000, 3: 3_000_000}  # grid nodes, before the grid is coarsened


@jit
def _splat(points, volume, h, origin, dx, shape, field):
    """Add each particle's volume, spread with a Wendland C2 kernel of support h (m),
    onto the grid nodes origin + (i, j, k) dx of field (shape = field.shape)."""
    dim = points.shape[1]
    norm = 7.0 / (np.pi * h**2) if dim == 2 else 21.0 / (2.0 * np.pi * h**3)
    reach = int(np.ceil(h / dx))
    nz = shape[2] if dim == 3 else 1
    cell = np.zeros(3, np.int64)
    for p in range(points.shape[0]):
        for a in range(dim):
            cell[a] = int(np.floor((points[p, a] - origin[a]) / dx))
        z_lo = max(cell[2] - reach, 0) if dim == 3 else 0
        z_hi = min(cell[2] + reach + 1, nz) if dim == 3 else 1
        for i in range(max(cell[0] - reach, 0), min(cell[0] + reach + 1, shape[0])):
            ddx = origin[0] + i * dx - points[p, 0]
            for j in range(max(cell[1] - reach, 0), min(cell[1] + reach + 1, shape[1])):
                ddy = origin[1] + j * dx - points[p, 1]
                for k in range(z_lo, z_hi):
                    r2 = ddx * ddx + ddy * ddy
                    if dim == 3:
                        ddz = origin[2] + k * dx - points[p, 2]
                        r2 += ddz * ddz
                    q = np.sqrt(r2) / h
                    if q < 1.0:
                        field[i, j, k] += volume * norm * (1.0 - q) ** 4 * (1.0 + 4.0 * q)


def fluid_fraction_grid(positions, radius: float, h: float, dim: int, volume=None,
                        grid_spacing=None, max_cells: int | None = None):
    """pv.ImageData with point array 'fraction': the fluid volume fraction (about 1 inside).

    Each particle carries its volume (m^dim; default (2 radius)^dim), spread
    with a Wendland kernel of support max(h, 3 particle spacings, 3 grid
    spacings), the particle spacing being volume^(1/dim): wide enough to
    smooth out the particle-scale noise of a moving fluid. The grid covers
    the particles' bounding box padded by the support plus two cells, with
    spacing max(radius, support / 4) in 3D, half that in 2D (or grid_spacing,
    m), made coarser if it would exceed max_cells nodes.
    """
    import pyvista as pv

    pos = np.asarray(positions, dtype=np.float64)[:, :dim]
    volume = (2.0 * radius) ** dim if volume is None else float(volume)
    reach = max(h, 3.0 * volume ** (1.0 / dim))
    dx = float(grid_spacing or max(radius, reach / 4) / (1 if dim == 3 else 2))
    cap = max_cells or MAX_SURFACE_CELLS[dim]
    while True:  # the margin grows with dx, so a coarser grid may take a few tries
        support = max(reach, 3 * dx)
        counts = np.ceil((np.ptp(pos, axis=0) + 2 * support + 4 * dx) / dx).astype(np.int64) + 1
        if np.prod(counts) <= cap:
            break
        dx *= 1.02 * (np.prod(counts) / cap) ** (1.0 / dim)
    lo = pos.min(axis=0) - support - 2 * dx
    shape = np.ones(3, dtype=np.int64)
    shape[:dim] = counts
    field = np.zeros(tuple(shape), dtype=np.float64)
    origin = np.zeros(3)
    origin[:dim] = lo
    _splat(pos, volume, support, origin, dx, shape, field)
    grid = pv.ImageData(dimensions=tuple(int(n) for n in shape), spacing=(dx, dx, dx),
                        origin=origin)
    grid.point_data["fraction"] = field.ravel(order="F")
    return grid


def surface_mesh(positions, radius: float, h: float, dim: int, volume=None, level: float = 0.5,
                 smooth: bool = True, grid_spacing=None, max_cells: int | None = None):
    """The fluid surface of particles as pv.PolyData (m).

    3D: a closed triangle surface, the level set fraction = level of
    fluid_fraction_grid (flying edges), Taubin-smoothed, with point normals.
    2D: the filled region fraction >= level, triangulated in the z = 0 plane,
    with the point array 'fraction'.
    positions (n, dim) m; radius m (particle radius); h m (kernel support);
    volume m^dim per particle (default (2 radius)^dim).
    """
    import pyvista as pv

    if len(positions) == 0:
        return pv.PolyData()
    grid = fluid_fraction_grid(positions, radius, h, dim, volume, grid_spacing, max_cells)
    if dim == 2:
        fill = grid.clip_scalar(scalars="fraction", value=level, invert=False)
        return _polydata(fill).clean()
    mesh = grid.contour([level], scalars="fraction", method="flying_edges")
    if mesh.n_cells == 0:
        return pv.PolyData()
    if smooth:
        mesh = mesh.smooth_taubin(n_iter=20, pass_band=0.05)
    return mesh.compute_normals(cell_normals=False, split_vertices=False, auto_orient_normals=False)


def _polydata(dataset):
    """The outer surface of any VTK dataset as pv.PolyData (same in every pyvista version)."""
    import pyvista as pv
    from vtkmodules.vtkFiltersGeometry import vtkGeometryFilter

    geometry = vtkGeometryFilter()
    geometry.SetInputData(dataset)
    geometry.Update()
    return pv.wrap(geometry.GetOutput())
