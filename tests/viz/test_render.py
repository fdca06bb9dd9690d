"""Rendering sphsim runs (sphsim/viz/render.py): pictures, movies, surfaces, bad input."""

import os

import h5py
import imageio.v2 as imageio
import numpy as np
import pytest
from click.testing import CliRunner

from sphsim.errors import InputError
from sphsim.io.reader import open_run
from sphsim.viz.render import (FrameRenderer, color_range, nice_range, parse_camera, parse_clim,
                               parse_size, plan_output, quantity_title, render, render_command,
                               view_axes)
from sphsim.viz.surface import fluid_fraction_grid, surface_mesh

try:
    from . import _synth
except ImportError:  # tests/ is not a package
    import _synth

SMALL = "480x270"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Synthetic runs, written once for this module."""
    d = tmp_path_factory.mktemp("runs")
    return {
        "block3d": _synth.resting_block_3d(d / "block3d.h5"),
        "block2d": _synth.block_2d(d / "block2d.h5"),
        "emitter": _synth.emitter_run(d / "emitter.h5"),
        "unstable": _synth.unstable_run(d / "unstable.h5"),
        "block3d64": _synth.resting_block_3d(d / "block3d64.h5", precision="float64"),
    }


def invoke(*args):
    return CliRunner().invoke(render_command, [str(a) for a in args])


def movie_frames(path) -> int:
    with imageio.get_reader(path) as reader:
        return reader.count_frames()


def water_pixels(image):
    """Mask of clearly blue pixels (the fluid), not the grey walls or pale background."""
    r, g, b = (image[..., i].astype(int) for i in range(3))
    return (b - r > 60) & (b > 90)


def columns_of_domain(image_width, has_bar=True):
    """Pixel columns of the domain's left half and right half (the fit region, see
    FrameRenderer._place_camera: view x from -0.94 to 0.70 with a colour bar)."""
    x0, x1 = -0.94, 0.70 if has_bar else 0.94
    to_px = lambda v: int((v + 1) / 2 * image_width)
    mid = (x0 + x1) / 2
    return slice(to_px(x0), to_px(mid) - 5), slice(to_px(mid) + 15, to_px(x1))


def assert_fluid_on_the_left(image, has_bar=True):
    mask = water_pixels(image)
    left, right = columns_of_domain(image.shape[1], has_bar)
    fluid_left = mask[:, left].mean()
    fluid_right = mask[:, right].mean()
    assert fluid_left > 0.15, f"too little fluid where the block is ({fluid_left:.3f})"
    assert fluid_right < 0.02, f"fluid where there is none ({fluid_right:.3f})"


# -- pictures ---------------------------------------------------------------

@pytest.mark.parametrize("name, camera", [("block3d", "front"), ("block2d", None),
                                          ("block3d64", "front")])
def test_still_shows_the_block_where_it_is(runs, tmp_path, name, camera):
    out = tmp_path / "still.png"
    args = [runs[name], "--still", "0", "--out", out, "--size", SMALL, "--quiet"]
    result = invoke(*args, *(["--camera", camera] if camera else []))
    assert result.exit_code == 0, result.output
    image = imageio.imread(out)
    assert image.shape == (270, 480, 3)
    assert_fluid_on_the_left(image)


def test_surface_still_shows_the_block_where_it_is(runs, tmp_path):
    for name in ("block3d", "block2d"):
        out = tmp_path / f"{name}.png"
        result = invoke(runs[name], "--surface", "--still", "0", "--out", out, "--size", SMALL,
                        "--camera", "front", "-q")
        assert result.exit_code == 0, result.output
        assert_fluid_on_the_left(imageio.imread(out), has_bar=False)


def test_time_label_and_colour_bar(runs):
    with open_run(runs["block3d"]) as run:
        renderer = FrameRenderer(run, clim=(0.0, 1.0), size=(320, 180))
        try:
            renderer.draw(2)
            assert renderer.clock.GetInput() == "t = 0.100 s"
            bars = renderer.plotter.scalar_bars
            assert "speed [m/s]" in bars.keys()
        finally:
            renderer.close()


def test_colour_by_none_and_density_render(runs, tmp_path):
    for how in ("none", "density", "pressure"):
        out = tmp_path / f"{how}.png"
        result = invoke(runs["block2d"], "--color-by", how, "--frames", "1", "--out", out,
                        "--size", SMALL, "-q")
        assert result.exit_code == 0, result.output
        # every colouring draws the water blue (the one colour of "none", the water colour
        # map of the others)
        assert water_pixels(imageio.imread(out)).any(), how


def test_quantity_titles_have_units():
    assert quantity_title("speed", 3) == "speed [m/s]"
    assert quantity_title("density", 3) == "density [kg/m³]"
    assert quantity_title("density", 2) == "density [kg/m²]"
    assert quantity_title("pressure", 2) == "pressure [Pa]"


def test_colour_range_is_fixed_over_the_run_and_skips_the_failed_frame(runs, tmp_path):
    with open_run(runs["block2d"]) as run:
        lo, hi = color_range(run, [0, 1, 2], "speed")
        assert lo == 0.0 and 3 * 0.39 <= hi <= 1.5  # speeds grow to 3 x 0.39 m/s by frame 2
    path = _synth.block_2d(tmp_path / "blowup.h5", state="unstable", failed_frame=2)
    with h5py.File(path, "a") as f:
        offset = f["frames/offset"][2]
        f["particles/velocity"][offset:] = 1e6  # the failing frame blew up
    with open_run(path) as run:
        assert color_range(run, [0, 1, 2], "speed")[1] < 2.0


def test_nice_range():
    assert nice_range(0.0, 0.29) == pytest.approx((0.0, 0.3))
    assert nice_range(998.3, 1004.2) == pytest.approx((998.0, 1006.0))


def test_view_axes_put_up_against_gravity(runs, tmp_path):
    with open_run(runs["block3d"]) as run:  # gravity -y
        up, right, forward = view_axes(run)
        np.testing.assert_allclose(up, [0, 1, 0])
        np.testing.assert_allclose(right, [1, 0, 0])
    with open_run(runs["emitter"]) as run:  # no gravity in 3D: +z up
        np.testing.assert_allclose(view_axes(run)[0], [0, 0, 1])
    path = _synth.write_run(tmp_path / "gx.h5", [{"position": np.zeros((1, 3))}], dim=3,
                            spacing=0.1, gravity=(9.81, 0, 0))
    with open_run(path) as run:
        up, right, _ = view_axes(run)
        np.testing.assert_allclose(up, [-1, 0, 0])
        assert abs(right @ up) < 1e-12


# -- movies and folders -----------------------------------------------------

def test_mp4_has_one_picture_per_frame(runs, tmp_path):
    out = tmp_path / "movie.mp4"
    result = invoke(runs["emitter"], "--out", out, "--size", SMALL, "-q")  # 0 particles at first
    assert result.exit_code == 0, result.output
    with imageio.get_reader(out) as reader:
        assert reader.count_frames() == 4
        assert reader.get_meta_data()["fps"] == pytest.approx(20)  # 0.05 s apart: real time
    assert not [p for p in os.listdir(tmp_path) if "partial" in p]


def test_default_output_is_an_mp4_next_to_the_input(tmp_path):
    path = _synth.block_2d(tmp_path / "out.h5", n_frames=2)
    written = render(path, size=(320, 180), progress=False)
    assert written == tmp_path / "out.mp4"
    assert movie_frames(written) == 2


def test_gif_and_every(runs, tmp_path):
    out = tmp_path / "movie.gif"
    result = invoke(runs["emitter"], "--out", out, "--every", "2", "--size", SMALL, "-q")
    assert result.exit_code == 0, result.output
    assert len(imageio.mimread(out)) == 2


def test_png_folder(runs, tmp_path):
    out = tmp_path / "frames"
    result = invoke(runs["block3d"], "--out", f"{out}/", "--frames", "0,2", "--size", SMALL, "-q")
    assert result.exit_code == 0, result.output
    assert sorted(os.listdir(out)) == ["frame_00000.png", "frame_00002.png"]


def test_a_run_that_went_unstable_renders_with_a_note(runs, tmp_path):
    out = tmp_path / "u.mp4"
    result = invoke(runs["unstable"], "--out", out, "--size", SMALL)
    assert result.exit_code == 0, result.output
    assert "went unstable at frame 2" in result.stderr
    assert movie_frames(out) == 3


def test_ctrl_c_leaves_no_movie_behind(runs, tmp_path, monkeypatch):
    calls = []

    def interrupted_draw(self, k):
        calls.append(k)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return np.zeros((180, 320, 3), np.uint8)

    monkeypatch.setattr(FrameRenderer, "draw", interrupted_draw)
    result = invoke(runs["emitter"], "--out", tmp_path / "m.mp4", "--size", "320x180", "-q")
    assert result.exit_code == 130
    assert os.listdir(tmp_path) == []


# -- the surface ------------------------------------------------------------

def test_surface_of_a_resting_block_is_closed_and_fits_it(runs):
    with open_run(runs["block3d"]) as run:
        pos = run.frame(0)["position"]
        mesh = surface_mesh(pos, run.particle_radius, run.smoothing_length, 3)
    assert mesh.n_cells > 100
    assert mesh.n_open_edges == 0
    assert mesh.is_manifold
    # the block of particle volumes is [0, 0.5] x [0, 0.3] x [0, 0.5]; the kernel
    # (3 particle spacings) rounds its edges and corners a little
    np.testing.assert_allclose(mesh.bounds, [0, 0.5, 0, 0.3, 0, 0.5], atol=0.02)
    assert mesh.volume == pytest.approx(0.5 * 0.3 * 0.5, rel=0.12)


def test_surface_of_a_2d_block_fills_it(runs):
    with open_run(runs["block2d"]) as run:
        mesh = surface_mesh(run.frame(0)["position"], run.particle_radius,
                            run.smoothing_length, 2)
    assert mesh.area == pytest.approx(0.5 * 0.4, rel=0.03)
    np.testing.assert_allclose(mesh.bounds[:4], [0, 0.5, 0, 0.4], atol=0.01)


def test_surface_grid_is_capped():
    pos = _synth.lattice([0, 0, 0], [1, 1, 1], 0.05)
    grid = fluid_fraction_grid(pos, radius=0.025, h=0.1, dim=3, max_cells=50_000)
    assert 25_000 < grid.n_points <= 50_000
    assert grid.point_data["fraction"].max() == pytest.approx(1.0, abs=0.05)
    mesh = surface_mesh(pos, radius=0.025, h=0.1, dim=3, max_cells=50_000)
    assert mesh.n_open_edges == 0 and mesh.n_cells > 0


def test_no_surface_from_no_particles():
    assert surface_mesh(np.zeros((0, 3)), radius=0.01, h=0.04, dim=3).n_cells == 0


# -- option parsing ---------------------------------------------------------

def test_option_parsers():
    assert parse_size("640x360") == (640, 360)
    assert parse_clim("0,2.5") == (0.0, 2.5)
    assert parse_camera("iso") == "iso"
    assert parse_camera("1,2,3;0,0,0;0,0,1") == [(1, 2, 3), (0, 0, 0), (0, 0, 1)]
    for bad in (lambda: parse_size("big"), lambda: parse_clim("2,1"),
                lambda: parse_camera("1,2;3")):
        with pytest.raises(InputError):
            bad()


def test_output_kinds(tmp_path):
    run = tmp_path / "r.h5"
    assert plan_output(run, None, None).path == tmp_path / "r.mp4"
    assert plan_output(run, None, 0.5).path == tmp_path / "r_t0.5s.png"
    assert plan_output(run, str(tmp_path / "x.gif"), None).kind == "gif"
    assert plan_output(run, str(tmp_path / "pngs") + "/", None).kind == "pngdir"
    assert plan_output(run, str(tmp_path / "noext"), None).kind == "pngdir"


# -- bad input: one clear line, exit status 2, nothing left behind ----------

def assert_clean_failure(result, *words):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sphsim: error: "), result.stderr
    for word in words:
        assert word in lines[0]


def test_not_an_hdf5_file(tmp_path):
    path = tmp_path / "notes.h5"
    path.write_text("not a run")
    assert_clean_failure(invoke(path, "--out", tmp_path / "m.mp4"), "is not an HDF5 file")
    assert sorted(os.listdir(tmp_path)) == ["notes.h5"]


def test_an_hdf5_file_sphsim_did_not_write(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(3)
    assert_clean_failure(invoke(path), "not written by sphsim")
    assert sorted(os.listdir(tmp_path)) == ["other.h5"]


def test_a_missing_file(tmp_path):
    assert_clean_failure(invoke(tmp_path / "nope.h5"), "does not exist")


@pytest.mark.parametrize("out", ["m.mp4", "pngs/"])
def test_frames_outside_the_run(runs, tmp_path, out):
    result = invoke(runs["block3d"], "--frames", "40", "--out", f"{tmp_path}/{out}")
    assert_clean_failure(result, "frame 40 is outside the run: it has 3 frames (0..2)")
    result = invoke(runs["block3d"], "--frames", "5..40", "--out", f"{tmp_path}/{out}")
    assert_clean_failure(result, "frame range '5..40' selects no frame: the run has 3 frames")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("where", ["missing-folder/m.mp4", "a-file/m.mp4"])
def test_unwritable_output(runs, tmp_path, where):
    (tmp_path / "a-file").write_text("x")
    assert_clean_failure(invoke(runs["block3d"], "--out", tmp_path / where), "cannot write")
    assert sorted(os.listdir(tmp_path)) == ["a-file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_read_only_folder(runs, tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        assert_clean_failure(invoke(runs["block3d"], "--out", folder / "m.mp4"), "cannot write")
    finally:
        folder.chmod(0o700)


@pytest.mark.parametrize("args, words", [
    (["--clim", "3,1"], "--clim"),
    (["--size", "huge"], "--size"),
    (["--camera", "sideways"], "--camera"),
    (["--out", "movie.avi"], "unsupported type"),
    (["--still", "99"], "outside the run"),
    (["--still", "0", "--frames", "1"], "not both"),
    (["--out", "one.png"], "one image"),
])
def test_bad_options(runs, tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    assert_clean_failure(invoke(runs["block3d"], *args), words)
    assert os.listdir(tmp_path) == []


def test_missing_gl_library_is_a_clear_error(runs, tmp_path, monkeypatch):
    import sphsim.viz.render

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(sphsim.viz.render, "_loadable", lambda name, soname: False)
    result = invoke(runs["block3d"], "--out", tmp_path / "m.mp4")
    assert result.exit_code == 1
    assert result.stderr.startswith("sphsim: error: cannot render off-screen: libEGL.so.1")
    assert os.listdir(tmp_path) == []


def test_camera_presets_are_3d_only(runs, tmp_path):
    assert_clean_failure(invoke(runs["block2d"], "--camera", "iso", "--out", tmp_path / "m.mp4"),
                         "only applies to 3D runs")


def test_colour_by_a_field_that_was_not_written(tmp_path):
    path = _synth.block_2d(tmp_path / "p.h5", fields=("position",))
    assert_clean_failure(invoke(path, "--out", tmp_path / "m.mp4"), "no velocity field")
    assert sorted(os.listdir(tmp_path)) == ["p.h5"]


@pytest.mark.parametrize("size", [(480, 270), (320, 180), (1280, 720), (1920, 1080)])
def test_the_time_label_fits_in_the_picture(runs, size):
    from sphsim.io.reader import open_run
    from sphsim.viz.render import FrameRenderer

    with open_run(runs["block3d"]) as run:
        r = FrameRenderer(run, size=size)
        try:
            r.draw(1)
            box = [0.0] * 4
            r.clock.GetBoundingBox(r.plotter.renderer, box)
            x, y = r.clock.GetPosition()
            w, h = size
            assert x * w >= 0 and x * w + box[1] <= w
            assert y * h >= 0 and y * h + box[3] <= h - 2  # inside, with a margin at the top
            assert box[3] - box[2] >= 8  # still readable
            assert r.clock.GetInput().startswith("t = 0.05")
        finally:
            r.close()
