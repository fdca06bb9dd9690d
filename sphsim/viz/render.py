"""Render a sphsim run to an MP4, a GIF, a folder of PNG frames, or one still.

    sphsim render out.h5                      # out.mp4, every frame
    sphsim render out.h5 --still 0.5          # out_t0.5s.png
    sphsim render out.h5 --surface --out frames/

Particles are drawn as shaded spheres of the particle radius, coloured by a
quantity on a fixed colour range over the whole run. With --surface a fluid
surface is drawn instead: a volume-fraction field splatted on a grid and
contoured at one half (viz/surface.py). Rendering is off-screen (VTK via
EGL or OSMesa); see docs/render.md.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from ..console import HELP, friendly, note, progress_bar, require
from ..errors import InputError, SphsimError
from ..io.files import check_folder, check_target, write_atomically
from ..io.reader import Run, open_run
from .surface import surface_mesh

COLOR_QUANTITIES = ("speed", "density", "pressure", "none")
CAMERA_PRESETS = ("iso", "front", "side", "top")

BACKGROUND_TOP, BACKGROUND_BOTTOM = "#dfe8f2", "#ffffff"
# speed: slow water deep blue, fast water pale (foam)
WATER_COLORS = ("#08306b", "#0f5aa3", "#2f86cf", "#6cb6ea", "#b5e2fa")
SURFACE_COLOR = "#4f9fe0"
SURFACE_EDGE_COLOR = "#1c5c9c"
FLOOR_COLOR = "#d3d9df"
OBSTACLE_COLOR = "#9aa3ad"
LINE_COLOR = "#40464d"

# Fragment shader for the point-gaussian mapper: a sphere impostor with a
# diffuse term and a small specular highlight, in view coordinates.
SPHERE_SPLAT_SHADER = """//VTK::Color::Impl
float r2 = dot(offsetVCVSOutput.xy, offsetVCVSOutput.xy);
if (r2 > 1.0) { discard; }
vec3 sphereNormal = vec3(offsetVCVSOutput.xy, sqrt(1.0 - r2));
vec3 toLight = normalize(vec3(0.35, 0.55, 1.0));
float diffuse = max(dot(sphereNormal, toLight), 0.0);
float specular = pow(max(dot(reflect(-toLight, sphereNormal), vec3(0.0, 0.0, 1.0)), 0.0), 24.0);
diffuseColor = diffuseColor * (0.3 + 0.75 * diffuse) + vec3(0.25 * specular);
ambientColor = vec3(0.0);
"""


# -- option parsing -------------------------------------------------------

def parse_size(text: str) -> tuple[int, int]:
    """'1280x720' -> (1280, 720) pixels."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"cannot read --size {text!r}: use WIDTHxHEIGHT, e.g. 1280x720") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise InputError(f"--size {text} is out of range: each side must be 16..8192 pixels")
    return w, h


def parse_clim(text: str) -> tuple[float, float]:
    """'0,2.5' -> (0.0, 2.5), in the units of the colour quantity."""
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"cannot read --clim {text!r}: use MIN,MAX, e.g. 0,2.5") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"--clim {text}: MIN must be less than MAX, both finite")
    return lo, hi


def parse_camera(text: str | None):
    """A preset name, or 'px,py,pz;fx,fy,fz;ux,uy,uz' (position; focal point; view up) in m."""
    if text is None or text in CAMERA_PRESETS:
        return text
    try:
        triples = [tuple(float(v) for v in part.split(",")) for part in text.split(";")]
    except ValueError:
        triples = []
    if len(triples) != 3 or any(len(t) != 3 for t in triples):
        raise InputError(
            f"cannot read --camera {text!r}: use one of {', '.join(CAMERA_PRESETS)}, "
            "or 'px,py,pz;fx,fy,fz;ux,uy,uz' (position; focal point; view up)"
        )
    return triples


# -- output ---------------------------------------------------------------

@dataclass
class Output:
    """Where the pictures go. kind: 'mp4', 'gif', 'png' (one image) or 'pngdir'."""

    kind: str
    path: Path

    @property
    def folder(self) -> Path:
        return self.path if self.kind == "pngdir" else self.path.parent


def plan_output(run_path: Path, out: str | None, still: float | None) -> Output:
    """The output named by --out (or the default for the run at run_path); no side effects."""
    still_name = f"{run_path.stem}_t{still:g}s.png" if still is not None else None
    if out is None:
        return Output("png", run_path.with_name(still_name)) if still_name else \
            Output("mp4", run_path.with_suffix(".mp4"))
    path = Path(out)
    if out.endswith(("/", os.sep)) or path.is_dir() or path.suffix == "":
        return Output("png", path / still_name) if still_name else Output("pngdir", path)
    kind = path.suffix.lower().lstrip(".")
    if kind not in ("mp4", "gif", "png"):
        raise InputError(
            f"cannot write {path}: unsupported type {path.suffix!r}; use .mp4, .gif, "
            ".png (with --still), or a folder (ending in /) for PNG frames"
        )
    if still_name and kind != "png":
        raise InputError(f"--still writes one PNG image, not {path.name}: use --out NAME.png")
    return Output(kind, path)


def check_output(output: Output, frames=(), overwrite: bool = False) -> None:
    """Check output can be written: its folder exists (PNG folders are made) and takes files,
    and no file is replaced without overwrite (the rule of files.check_target, as `sphsim
    run` has it)."""
    if output.kind != "pngdir" and output.path.is_dir():
        raise InputError(f"cannot write {output.path}: it is a folder")
    if output.kind != "pngdir" and not output.folder.is_dir():
        raise InputError(f"cannot write {output.path}: folder {output.folder} does not exist")
    if output.kind == "pngdir":
        if output.path.is_dir():
            for k in frames:
                check_target(output.path / f"frame_{k:05d}.png", overwrite, "render: output")
    else:
        check_target(output.path, overwrite, "render: output")
    check_folder(output.folder)


def write_images(output: Output, images, frames: list[int], fps: float) -> None:
    """Write the images (an iterator of HxWx3 uint8 arrays, one per frame) to output."""
    import imageio.v2 as imageio

    if output.kind == "mp4":
        def write(tmp):
            movie = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                       quality=8, pixelformat="yuv420p", macro_block_size=2,
                                       ffmpeg_log_level="error")
            try:
                for image in images:
                    movie.append_data(image)
            finally:  # also on errors: wait for ffmpeg, or it writes the file after we delete it
                movie.close()
    elif output.kind == "gif":
        def write(tmp):
            from PIL import Image

            pictures = [Image.fromarray(image).quantize(colors=255, dither=Image.Dither.NONE)
                        for image in images]
            pictures[0].save(tmp, format="GIF", save_all=True, append_images=pictures[1:],
                             duration=max(20, round(1000 / fps)), loop=0)
    elif output.kind == "png":
        def write(tmp):
            for image in images:
                imageio.imwrite(tmp, image, format="PNG")
    else:
        for k, image in zip(frames, images):
            write_atomically(output.path / f"frame_{k:05d}.png",
                              lambda tmp: imageio.imwrite(tmp, image, format="PNG"))
        return
    write_atomically(output.path, write)


# -- what to draw ---------------------------------------------------------

def quantity_title(color_by: str, dim: int) -> str:
    """Scalar bar title with units, e.g. 'speed [m/s]'."""
    return {"speed": "speed [m/s]", "density": f"density [kg/m{'³' if dim == 3 else '²'}]",
            "pressure": "pressure [Pa]"}[color_by]


def _needed_field(color_by: str) -> str | None:
    return {"speed": "velocity", "density": "density", "pressure": "pressure"}.get(color_by)


def check_color_by(run: Run, color_by: str) -> None:
    if color_by not in COLOR_QUANTITIES:
        raise InputError(f"--color-by {color_by!r}: use one of {', '.join(COLOR_QUANTITIES)}")
    field = _needed_field(color_by)
    if field and field not in run.fields:
        raise InputError(
            f"cannot colour by {color_by}: {run.path} has no {field} field (it stores "
            f"{', '.join(run.fields)}); use --color-by none or add it to output.fields"
        )


def frame_values(run: Run, k: int, color_by: str):
    """(points (n, 3) float32 m, scalars (n,) float64 or None) of frame k.

    Particles with a non-finite position (a run that blew up) are left out.
    """
    field = _needed_field(color_by)
    data = run.frame(k, fields=("position",) + ((field,) if field else ()))
    pos = np.asarray(data["position"], dtype=np.float64)
    keep = np.all(np.isfinite(pos), axis=1)
    points = np.zeros((int(keep.sum()), 3), dtype=np.float32)
    points[:, : run.dim] = pos[keep]
    if field is None:
        return points, None
    values = np.asarray(data[field], dtype=np.float64)[keep]
    if color_by == "speed":
        values = np.linalg.norm(values, axis=1)
    return points, values


def color_range(run: Run, frames: list[int], color_by: str, sample: int = 20000):
    """Colour range (lo, hi) fixed over the frames: 0.5th..99.5th percentile (speed from 0),
    widened to round numbers. Up to 64 frames spread over the selection are
    read, up to about `sample` particles each.

    The failing frame of an unstable run is left out when there are others,
    so one blown-up step does not wash out the colours of the whole movie.
    """
    failed = run.status.get("failed_frame", -1)
    used = [k for k in frames if k != failed] or frames
    used = [used[i] for i in np.unique(np.linspace(0, len(used) - 1, 64).round().astype(int))]
    lows, highs = [], []
    for k in used:
        _, values = frame_values(run, k, color_by)
        values = values[np.isfinite(values)][:: max(1, len(values) // sample)]
        if len(values):
            lows.append(np.percentile(values, 0.5))
            highs.append(np.percentile(values, 99.5))
    lo = 0.0 if color_by == "speed" else (min(lows) if lows else 0.0)
    hi = max(highs) if highs else 1.0
    if hi - lo <= 1e-9 * max(1.0, abs(hi)):
        pad = 1.0 if color_by == "speed" else max(abs(lo) * 0.01, 1e-6)
        lo, hi = (lo, lo + pad) if color_by == "speed" else (lo - pad, hi + pad)
    return nice_range(lo, hi)


def nice_range(lo: float, hi: float) -> tuple[float, float]:
    """[lo, hi] widened to multiples of a round step (1, 2, 2.5 or 5 x 10^k), at most 6 steps."""
    span = hi - lo
    for step in sorted(m * 10.0 ** e for e in range(int(np.floor(np.log10(span))) - 1,
                                                    int(np.floor(np.log10(span))) + 2)
                       for m in (1.0, 2.0, 2.5, 5.0)):
        a, b = np.floor(lo / step + 1e-9) * step, np.ceil(hi / step - 1e-9) * step
        if round((b - a) / step) <= 6:
            return float(a), float(b)
    return lo, hi


def _n_labels(clim) -> int:
    """Labels for the colour bar: one per round step when the range is round, else 5."""
    lo, hi = clim
    for n in (6, 5, 4, 3, 7):
        step = (hi - lo) / (n - 1)
        mantissa = step / 10.0 ** np.floor(np.log10(step))
        if any(abs(mantissa - m) < 1e-6 for m in (1.0, 2.0, 2.5, 5.0)):
            return n
    return 5


def _label_format(clim, n_labels: int) -> str:
    """printf format showing every colour bar label exactly, with as few decimals as possible."""
    labels = np.linspace(clim[0], clim[1], n_labels)
    scale = max(abs(clim[0]), abs(clim[1]), 1e-300)
    if scale >= 1e6 or scale < 1e-3:
        return "%.3g"
    for decimals in range(6):
        if np.all(np.abs(np.round(labels, decimals) - labels) <= 1e-6 * scale):
            return f"%.{decimals}f"
    return "%.3g"


def water_colormap():
    from matplotlib.colors import LinearSegmentedColormap

    return LinearSegmentedColormap.from_list("sphsim_water", WATER_COLORS)


def check_camera(run: Run, camera) -> None:
    """Presets other than the face-on view only make sense in 3D."""
    if run.dim == 2 and camera not in (None, "front") and not isinstance(camera, list):
        raise InputError(f"--camera {camera} only applies to 3D runs: a 2D run is seen face "
                         "on (or give 'px,py,pz;fx,fy,fz;ux,uy,uz')")


def view_axes(run: Run):
    """(up, right, forward) unit 3-vectors: up opposite to gravity ("gravity.g").

    Without gravity: +y up in 2D, +z up in 3D. right is x unless up is
    (nearly) along x; forward = up x right points into the screen for 'front'.
    """
    g = run.gravity
    up = np.zeros(3)
    if g is None:
        up[1 if run.dim == 2 else 2] = 1.0
    else:
        up[: run.dim] = -g
        up /= np.linalg.norm(up)
    right = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right -= up * (right @ up)
    right /= np.linalg.norm(right)
    return up, right, np.cross(up, right)


def _bounds3(lo, hi) -> tuple:
    lo3, hi3 = np.zeros(3), np.zeros(3)
    lo3[: len(lo)], hi3[: len(hi)] = lo, hi
    return (lo3[0], hi3[0], lo3[1], hi3[1], lo3[2], hi3[2])


def _box_mesh(lo, hi, dim: int, z: float = 0.0):
    """Box [lo, hi] as a pv.Box (3D) or a filled rectangle at height z (2D)."""
    import pyvista as pv

    if dim == 3:
        return pv.Box(_bounds3(lo, hi))
    (x0, y0), (x1, y1) = lo, hi
    corners = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
    return pv.PolyData(corners, faces=[4, 0, 1, 2, 3])


def _floor_mesh(run: Run):
    """The wall of the 3D domain facing up (against gravity), as a quad.

    Drawn one particle radius below the wall, so that the spheres of the
    particles resting on it are not cut in half by it.
    """
    import pyvista as pv

    up, _, _ = view_axes(run)
    axis = int(np.argmax(np.abs(up)))
    below = run.particle_radius * (1 if up[axis] > 0 else -1)
    level = (run.domain_lo[axis] if up[axis] > 0 else run.domain_hi[axis]) - below
    a, b = [i for i in range(3) if i != axis]
    corners = np.zeros((4, 3))
    corners[:, axis] = level
    for row, (u, v) in enumerate([(0, 0), (1, 0), (1, 1), (0, 1)]):
        corners[row, a] = (run.domain_lo, run.domain_hi)[u][a]
        corners[row, b] = (run.domain_lo, run.domain_hi)[v][b]
    return pv.PolyData(corners, faces=[4, 0, 1, 2, 3])


# -- the renderer ---------------------------------------------------------

class FrameRenderer:
    """One off-screen plotter set up for a run; draw(k) returns frame k as an image."""

    def __init__(self, run: Run, *, color_by="speed", clim=None, size=(1280, 720),
                 camera=None, surface=False):
        _prepare_offscreen_gl()
        import pyvista as pv

        self.run, self.color_by, self.surface = run, color_by, surface
        theme = pv.themes.DocumentTheme()
        theme.allow_empty_mesh = True
        theme.font.color = "black"
        self.plotter = pv.Plotter(off_screen=True, window_size=list(size), theme=theme)
        self.plotter.set_background(BACKGROUND_BOTTOM, top=BACKGROUND_TOP)
        self._draw_walls()
        self.fluid = pv.PolyData()
        self.has_scalar_bar = not surface and color_by != "none"
        if surface:
            self._add_surface_actor()
        else:
            self._add_particle_actor(clim)
        # the time label scales with the window and sits a margin below its top edge, by
        # its measured height (at a fixed 13 pt and 93 % up, 480x270 cut it off)
        w, h = size
        self.clock = self.plotter.add_text(f"t = {0:.{_time_decimals(run.times)}f} s",
                                           position=(0.02, 0.5), viewport=True,
                                           font_size=int(np.clip(round(13 * h / 720), 8, 40)),
                                           color="black")
        _use_font(self.clock.GetTextProperty())
        box = [0.0] * 4
        self.clock.GetBoundingBox(self.plotter.renderer, box)
        margin = max(3.0, 0.02 * h)
        self.clock.SetPosition(max(3.0, 0.02 * w) / w, 1.0 - (box[3] - box[2] + margin) / h)
        self.time_decimals = _time_decimals(run.times)
        self._place_camera(camera)

    def _draw_walls(self) -> None:
        run, p = self.run, self.plotter
        walls = _box_mesh(run.domain_lo, run.domain_hi, run.dim)
        supersampled = self.surface and run.dim == 2  # thins lines: draw them wider
        p.add_mesh(walls.outline() if run.dim == 3 else walls.extract_all_edges(),
                   color=LINE_COLOR, line_width=3 if supersampled else 2, lighting=False)
        if run.dim == 3:
            p.add_mesh(_floor_mesh(run), color=FLOOR_COLOR, ambient=0.7, diffuse=0.3)
        for lo, hi in run.obstacles:
            if run.dim == 3:
                p.add_mesh(_box_mesh(lo, hi, 3), color=OBSTACLE_COLOR, opacity=0.45,
                           show_edges=True, edge_color=LINE_COLOR, line_width=1)
            else:  # a filled rectangle just behind the particles
                depth = -4.0 * run.particle_radius
                p.add_mesh(_box_mesh(lo, hi, 2, z=depth), color=OBSTACLE_COLOR,
                           show_edges=True, edge_color=LINE_COLOR, lighting=False)

    def _add_particle_actor(self, clim) -> None:
        import pyvista as pv

        colored = self.color_by != "none"
        if colored and clim is None:
            clim = color_range(self.run, list(range(self.run.n_frames)), self.color_by)
        # one placeholder point until the first draw (VTK needs data to set up colours)
        self.fluid.copy_from(pv.PolyData(np.zeros((1, 3))))
        if colored:
            self.fluid.point_data[self.color_by] = [clim[0]]
        actor = self.plotter.add_mesh(
            self.fluid, style="points_gaussian", emissive=False,
            scalars=self.color_by if colored else None, clim=clim, color=SURFACE_COLOR,
            cmap=water_colormap() if self.color_by == "speed" else "viridis",
            show_scalar_bar=False)
        actor.mapper.scale_factor = self.run.particle_radius
        actor.mapper.SetSplatShaderCode(SPHERE_SPLAT_SHADER)
        # the point-gaussian mapper draws direct RGBA colours (pyvista's '__rgba__')
        self.lookup_table = actor.mapper.lookup_table if colored else None
        if colored:
            n_labels = _n_labels(clim)
            bar = self.plotter.add_scalar_bar(
                title=quantity_title(self.color_by, self.run.dim), vertical=True,
                position_x=0.87, position_y=0.16, width=0.05, height=0.66,
                title_font_size=18, label_font_size=16, n_labels=n_labels,
                fmt=_label_format(clim, n_labels), color="black")
            bar.SetVerticalTitleSeparation(12)
            _use_font(bar.GetTitleTextProperty(), bar.GetLabelTextProperty())

    def _add_surface_actor(self) -> None:
        import pyvista as pv

        if self.run.dim == 3:
            self.plotter.add_mesh(self.fluid, color=SURFACE_COLOR, smooth_shading=True,
                                  specular=0.5, specular_power=40, ambient=0.3, diffuse=0.8)
        else:  # a filled region, darker towards its edge
            self.fluid.copy_from(pv.PolyData(np.zeros((1, 3))))
            self.fluid.point_data["fraction"] = [1.0]
            self.plotter.add_mesh(self.fluid, scalars="fraction", clim=(0.5, 0.65),
                                  cmap=[SURFACE_EDGE_COLOR, SURFACE_COLOR], lighting=False,
                                  show_scalar_bar=False)
            self.plotter.enable_anti_aliasing("ssaa")

    def _place_camera(self, camera) -> None:
        """Point the camera (preset or explicit) and, for presets, fit the domain in view."""
        p, run = self.plotter, self.run
        bounds = _bounds3(run.domain_lo, run.domain_hi)
        if isinstance(camera, list):
            p.camera_position = camera
            p.reset_camera_clipping_range()
            return
        center = np.array(bounds).reshape(3, 2).mean(axis=1)
        up, right, forward = view_axes(run)
        if run.dim == 2:  # face on, looking down -z at the x-y plane
            direction, view_up = np.array([0.0, 0.0, 1.0]), up
            p.enable_parallel_projection()
        else:
            direction = {"iso": 0.8 * right - 1.0 * forward + 0.75 * up, "front": -forward,
                         "side": right, "top": up}[camera or "iso"]
            view_up = forward if camera == "top" else up
        p.camera_position = [tuple(center + direction), tuple(center), tuple(view_up)]
        p.reset_camera(bounds=bounds)
        # free view region (normalized -1..1): room for the time label and colour bar
        right_edge = 0.70 if self.has_scalar_bar else 0.94
        self._fit_in_view(bounds, (-0.94, right_edge, -0.90, 0.80))

    def _fit_in_view(self, bounds, region) -> None:
        """Zoom and shift (camera window centre) so the box bounds fills region."""
        camera, renderer = self.plotter.camera, self.plotter.renderer
        corners = [(x, y, z) for x in bounds[:2] for y in bounds[2:4] for z in bounds[4:]]
        x0, x1, y0, y1 = region
        for _ in range(3):  # perspective makes one step approximate
            view = np.array([_world_to_view(renderer, c) for c in corners])
            lo, hi = view.min(axis=0), view.max(axis=0)
            size = np.maximum(hi - lo, 1e-9)
            camera.Zoom(min((x1 - x0) / size[0], (y1 - y0) / size[1]))
            view = np.array([_world_to_view(renderer, c) for c in corners])
            mid = (view.min(axis=0) + view.max(axis=0)) / 2
            wx, wy = camera.GetWindowCenter()
            camera.SetWindowCenter(wx + mid[0] - (x0 + x1) / 2, wy + mid[1] - (y0 + y1) / 2)
        renderer.ResetCameraClippingRange()

    def draw(self, k: int) -> np.ndarray:
        """Frame k as an (height, width, 3) uint8 image."""
        import pyvista as pv

        run = self.run
        points, values = frame_values(run, k, "none" if self.surface else self.color_by)
        if self.surface:
            new = surface_mesh(points[:, : run.dim], run.particle_radius, run.smoothing_length,
                               run.dim, volume=run.particle_volume)
        else:
            new = pv.PolyData(points)
            if self.lookup_table is not None and len(values):
                rgba = np.round(self.lookup_table(values) * 255).astype(np.uint8)
                new.point_data["__rgba__"] = rgba
        self.fluid.copy_from(new, deep=False)
        self.clock.SetInput(f"t = {run.times[k]:.{self.time_decimals}f} s")
        self.plotter.renderer.reset_camera_clipping_range()
        self.plotter.render()
        return self.plotter.screenshot(return_img=True)

    def close(self) -> None:
        self.plotter.close()


def _time_decimals(times) -> int:
    """Decimals that tell frames apart: 3 (ms), more for finer frame intervals."""
    steps = np.diff(times)
    steps = steps[steps > 0]
    if not len(steps):
        return 3
    return int(np.clip(np.ceil(-np.log10(np.min(steps)) - 1e-9), 3, 9))


def _use_font(*text_properties) -> None:
    """Draw text in DejaVu Sans (from matplotlib) when available: VTK's own Arial
    draws square brackets as round ones."""
    try:
        import matplotlib
    except ImportError:
        return
    font = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    if font.is_file():
        for prop in text_properties:
            prop.SetFontFamily(4)  # VTK_FONT_FILE
            prop.SetFontFile(str(font))


def _world_to_view(renderer, point) -> tuple[float, float]:
    """Normalized view coordinates (-1..1 across the window) of a world point."""
    renderer.SetWorldPoint(*point, 1.0)
    renderer.WorldToView()
    x, y, _ = renderer.GetViewPoint()
    return x, y


# VTK off-screen windows and the shared library each one loads
_OFFSCREEN_LIBRARIES = {"vtkEGLRenderWindow": ("EGL", "libEGL.so.1"),
                        "vtkOSOpenGLRenderWindow": ("OSMesa", "libOSMesa.so.8")}


def _prepare_offscreen_gl() -> None:
    """Without a display, use VTK's EGL window (unless the user chose one), and check
    its library is installed: VTK crashes without it instead of saying so."""
    if os.environ.get("DISPLAY"):
        return
    window = os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    if window in _OFFSCREEN_LIBRARIES and not _loadable(*_OFFSCREEN_LIBRARIES[window]):
        name, soname = _OFFSCREEN_LIBRARIES[window]
        raise SphsimError(
            f"cannot render off-screen: {soname} ({name}) is not installed; on Debian or Ubuntu "
            "install libegl1 libgl1-mesa-dri, or libosmesa6 and set "
            "VTK_DEFAULT_OPENGL_WINDOW=vtkOSOpenGLRenderWindow (see docs/render.md)"
        )


def _loadable(name: str, soname: str) -> bool:
    import ctypes
    import ctypes.util

    for candidate in (soname, ctypes.util.find_library(name)):
        if candidate:
            try:
                ctypes.CDLL(candidate)
                return True
            except OSError:
                pass
    return False


# -- render() -------------------------------------------------------------

def default_fps(run: Run, frames: list[int]) -> float:
    """Frames per second that play the run in real time, kept within 1..60."""
    if len(frames) < 2:
        return 30.0
    dt = float(np.median(np.diff(run.times[frames])))
    return float(np.clip(round(1.0 / dt) if dt > 0 else 30.0, 1, 60))


def _report_run_state(run: Run) -> None:
    state = run.status_state
    if state == "complete":
        return
    have = f"rendering the {run.n_frames} frame{'' if run.n_frames == 1 else 's'} it has"
    if state == "unstable":
        failed = run.status.get("failed_frame", -1)
        where = f" at frame {failed}" if failed >= 0 else ""
        t = run.status.get("time", float("nan"))
        note(f"the run went unstable{where} (t = {t:.4g} s); {have}")
    elif state == "running" and run.killed:
        note(f"the run's writer was killed before it finished; {have} (`sphsim repair "
             f"{run.path}` marks it interrupted)")
    elif state == "running":
        note(f"the run is still being written; {have}")
    else:
        message = run.status.get("message") or ""
        note(f"the run stopped early ({state}{': ' + message if message else ''}); {have}")


def render(path, out=None, frames=None, every=1, fps=None, color_by="speed", clim=None,
           size=(1280, 720), camera=None, surface=False, still=None, progress=True,
           overwrite=False) -> Path:
    """Render the run at path; return the output path.

    out: .mp4, .gif, a folder for PNG frames (ends in '/', has no suffix, or
      exists), or .png (one frame or --still); default: path with .mp4
    frames: selection such as "0..100:5" (see reader.parse_frames) or a list
    every: keep every N-th selected frame
    fps: frames per second (default: real time, within 1..60)
    color_by: speed | density | pressure | none; clim: (lo, hi) in its units
    size: (width, height) pixels; camera: preset or [(pos), (focal), (up)]
    surface: draw a fluid surface instead of particles
    still: scene time (s): one PNG of the frame nearest it
    progress: progress bar and notes on stderr
    overwrite: replace an existing output file (else it is refused)
    """
    for module in ("pyvista", "imageio", "imageio_ffmpeg", "matplotlib"):
        require(module, "render", "sphsim render")
    if isinstance(size, str):
        size = parse_size(size)
    if isinstance(clim, str):
        clim = parse_clim(clim)
    camera = parse_camera(camera) if isinstance(camera, str) or camera is None else camera
    with open_run(path) as run:
        check_color_by(run, "none" if surface else color_by)
        check_camera(run, camera)
        if still is not None and frames is not None:
            raise InputError("give either --still or --frames, not both")
        output = plan_output(run.path, out, still)
        selected = _select(run, frames, every, still)
        if output.kind == "png" and len(selected) != 1:
            raise InputError(
                f"{output.path} is one image but {len(selected)} frames are selected: "
                "use --still T, a single frame (--frames 7), or a folder for PNG frames"
            )
        check_output(output, selected, overwrite)
        _prepare_offscreen_gl()
        if output.kind == "mp4":
            size = (size[0] + size[0] % 2, size[1] + size[1] % 2)
        if progress:
            _report_run_state(run)
        if clim is None and color_by != "none" and not surface:
            # one picture: colours as in a movie of the whole run, so stills compare
            span = selected if len(selected) > 1 else list(range(run.n_frames))
            clim = color_range(run, span, color_by)
        renderer = FrameRenderer(run, color_by=color_by, clim=clim, size=size,
                                 camera=camera, surface=surface)
        try:
            bar = progress_bar(selected, enabled=progress and len(selected) > 1, desc="render")
            images = (renderer.draw(k) for k in bar)
            write_images(output, images, selected, fps or default_fps(run, selected))
        finally:
            renderer.close()
    return output.path


def _select(run: Run, frames, every: int, still) -> list[int]:
    if still is not None:
        t_end = run.times[-1] if run.n_frames else 0.0
        slack = float(np.median(np.diff(run.times))) if run.n_frames > 1 else 0.0
        if run.n_frames and not (run.times[0] - slack <= still <= t_end + slack):
            raise InputError(f"--still {still:g} s is outside the run: its frames span "
                             f"t = {run.times[0]:g} .. {t_end:g} s")
        return [run.nearest_frame(still)]
    if isinstance(frames, (list, tuple, range)):
        return [run.check_frame(int(k)) for k in frames][::every]
    selected = run.select_frames(frames, every)
    if not selected:
        raise InputError(f"{run.path} has no complete frames to render")
    return selected


# -- the command ----------------------------------------------------------

@click.command("render", context_settings=HELP)
@click.argument("path")
@click.option("--out", "-o", metavar="PATH", help="out.mp4, out.gif, a folder DIR/ for PNG frames, or a .png "
              "with --still [default: the input's name with .mp4]")
@click.option("--frames", metavar="SEL", help="frames to render: all, 7, 0..10, 0..100:5, 20.., 1,4,9 [all]")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              metavar="N", help="keep every N-th selected frame")
@click.option("--fps", type=click.FloatRange(min=0.1, max=240), metavar="F", help="frames per second "
              "[default: real time, within 1..60]")
@click.option("--color-by", type=click.Choice(COLOR_QUANTITIES), default="speed",
              show_default=True, help="particle colour")
@click.option("--clim", metavar="MIN,MAX", help="colour range MIN,MAX in the quantity's units "
              "[default: fixed over the frames rendered; the whole run for one picture]")
@click.option("--size", default="1280x720", metavar="WxH", show_default=True, help="image size WxH in pixels")
@click.option("--camera", metavar="VIEW", help=f"{', '.join(CAMERA_PRESETS)} (3D; default iso), or "
              "'px,py,pz;fx,fy,fz;ux,uy,uz' (position; focal point; view up, m)")
@click.option("--surface", is_flag=True, help="draw the fluid surface instead of particles")
@click.option("--still", type=float, metavar="T",
              help="one PNG of the frame nearest scene time T (s)")
@click.option("--overwrite", is_flag=True, help="replace an existing output file")
@click.option("--quiet", "-q", is_flag=True, help="no progress bar or notes")
@friendly
def render_command(path, out, frames, every, fps, color_by, clim, size, camera, surface, still,
                   overwrite, quiet):
    """Render a sphsim output file to a movie, PNG frames, or a still image."""
    written = render(path, out=out, frames=frames, every=every, fps=fps, color_by=color_by,
                     clim=clim, size=parse_size(size), camera=camera, surface=surface,
                     still=still, progress=not quiet, overwrite=overwrite)
    if not quiet:
        click.echo(f"sphsim: wrote {written}", err=True)


if __name__ == "__main__":
    render_command()
