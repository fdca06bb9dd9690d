#!/usr/bin/env python
# Measures the surface methods of docs/render.md ("The surface method"); needs pysplashsurf
# (pip install pysplashsurf) besides sphsim[render]. Run: python benchmarks/surface_methods.py
"""VTK marching cubes (sphsim's surface_mesh) against pysplashsurf on a resting column of
100,800 particles (a 0.40 x 0.63 x 0.40 m lattice at 1 cm, the box of
tests/_synth.column_3d): wall time and the enclosed volume against the column's
0.1008 m^3. Each method runs twice (the first includes start-up)."""
import sys, time
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "tests"))
import numpy as np
import _synth
from sphsim.viz.surface import surface_mesh
import pysplashsurf, pyvista as pv

s = 0.01
pos = _synth.lattice([0, 0, 0], [0.40, 0.63, 0.40], s)
print("particles", len(pos), "true volume", 0.40 * 0.63 * 0.40)
for k in range(2):
    t0 = time.perf_counter(); m = surface_mesh(pos, s / 2, 2 * s, 3, volume=s ** 3); t1 = time.perf_counter()
    print(f"vtk flying edges + taubin: {t1 - t0:.2f} s, {m.n_cells} triangles, volume {m.volume:.4f} m^3")
r = s / 2
for k in range(2):
    t0 = time.perf_counter()
    out = pysplashsurf.reconstruction_pipeline(pos.astype(np.float64), particle_radius=r, rest_density=1000.0,
                                               smoothing_length=2.0, cube_size=1.0, iso_surface_threshold=0.6,
                                               mesh_smoothing_iters=25, mesh_cleanup=True)
    t1 = time.perf_counter()
    mesh = out[0] if isinstance(out, tuple) else out
    mw = mesh
    tri = getattr(mw, "mesh", mw)
    v = np.asarray(tri.vertices); f = np.asarray(tri.triangles)
    pm = pv.PolyData(v, np.column_stack([np.full(len(f), 3), f]).astype(np.int64).ravel())
    print(f"pysplashsurf: {t1 - t0:.2f} s, {len(f)} triangles, volume {pm.volume:.4f} m^3")
