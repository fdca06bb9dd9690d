"""Probes, gauges and wall forces ([[probe]], [[gauge]], [[force]]; solver/probes.py): what
they read in a tank at rest against hydrostatics, their output (/probes, the reader, the
`sphsim probes` command and its CSV), and bad tables refused with the key named.

Tolerances, for the settled 2D tank (0.6 m x 0.3 m of water, spacing 0.01 m, h = 2
spacings): at rest the particles' pressures sit within 0.4 % of rho0 g H of rho0 g depth
(tests/test_validation.py's tanks), and a Shepard average reproduces a linear field where
its support is whole, which the half-spacing offset from a wall and the mirror ghosts make
it: 1 % of rho0 g H for a probe (measured: -0.3 % at mid-depth on the side wall, +0.5 %
half a spacing above the floor), 1 % for the integrated wall force (-0.4 %); the gauge's
crossing is found on a line sampled every quarter spacing, so a quarter spacing (measured
-0.04 spacing).
"""

from __future__ import annotations

import csv
import math

import h5py
import numpy as np
import pytest

from conftest import straight_and_resumed, toml_text
from sphsim.errors import SceneError
from sphsim.io.reader import open_run
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation

RHO0, G, W, H, S = 1000.0, 9.81, 0.6, 0.3, 0.01


def tank(**extra) -> dict:
    t = {"scene": {"dim": 2}, "domain": {"hi": [W, 0.6]}, "fluid": {"spacing": S},
         "time": {"duration": 0.02, "settle": 0.5}, "output": {"interval": 0.01},
         "block": [{"lo": [0.0, 0.0], "hi": [W, H]}]}
    t.update(extra)
    return t


PROBES = dict(
    probes={"rate": 1000.0},
    probe=[{"name": "side", "at": [0.0, 0.15]}, {"name": "floor", "at": [0.3, 0.0]},
           {"name": "vx", "at": [0.3, 0.15], "field": "velocity_x"},
           {"name": "air", "at": [0.3, 0.5]}],
    gauge=[{"name": "level", "at": [0.3, 0.0]}, {"name": "level_wall", "at": [W, 0.0]}],
    force=[{"name": "wall", "lo": [W, 0.0], "hi": [W, H]}],
)


@pytest.fixture(scope="module")
def settled(tmp_path_factory):
    """The settled tank run with its probes to a file."""
    from sphsim.io.writer import Writer

    path = tmp_path_factory.mktemp("probes") / "tank.h5"
    sim = Simulation(parse_scene(toml_text(tank(**PROBES)), "tank.toml"))
    w = Writer.create(path, sim)
    sim.run(w)
    w.close("complete", "", sim)
    return sim, path


def test_a_tank_at_rest_reads_hydrostatic_pressure_level_and_force(settled):
    sim, path = settled
    with open_run(path) as run:
        pr = run.probes()
    t, it = pr["time"], pr["items"]
    # one sample at t = 0 (after settling), then at the first step at or after each 1/rate s
    k = np.arange(len(t))
    dt = 1.01 * sim.cfl * 0.5 * sim.h / sim.c  # the sound limit of a step at rest
    assert len(t) == 21 and t[0] == 0.0, t
    assert np.all(t >= k * 1e-3 * (1 - 1e-9)) and np.all(t < k * 1e-3 + dt), t
    scale = RHO0 * G * H
    side, floor = it["side"], it["floor"]
    # the side-wall sensor samples half a spacing into the fluid, at its own height
    assert side["sampled_at"] == pytest.approx([S / 2, 0.15])
    assert floor["sampled_at"] == pytest.approx([0.3, S / 2])
    assert np.abs(side["data"] - RHO0 * G * (H - 0.15)).max() < 0.01 * scale
    assert np.abs(floor["data"] - RHO0 * G * (H - S / 2)).max() < 0.01 * scale
    assert np.abs(it["vx"]["data"]).max() < 1e-6  # at rest (m/s)
    assert np.all(it["air"]["data"] == 0.0)  # above the water: dry, pressure 0
    for name in ("level", "level_wall"):
        assert np.abs(it[name]["data"] - H).max() < 0.25 * S, name
    f = it["wall"]["data"]
    assert f.shape == (len(t), 2) and it["wall"]["unit"] == "N/m"
    # the fluid pushes the right wall outwards (+x) with rho g H^2 / 2
    assert np.abs(f[:, 0] / (0.5 * RHO0 * G * H * H) - 1).max() < 0.01, f[:3]
    assert np.all(f[:, 1] == 0.0)


def test_the_output_holds_units_and_positions(settled):
    _, path = settled
    with h5py.File(path, "r") as f:
        g = f["probes"]
        assert g["time"].attrs["unit"] == "s"
        assert g["side"].attrs["unit"] == "Pa" and g["side"].attrs["kind"] == "probe"
        assert list(g["side"].attrs["at"]) == [0.0, 0.15]
        assert g["level"].attrs["unit"] == "m"
        assert list(g["wall"].attrs["normal"]) == [1.0, 0.0]
        assert g["wall"].attrs["area"] == pytest.approx(H)
        assert g["time"].shape[0] == g["side"].shape[0] == g["wall"].shape[0]


def test_csv_round_trip(settled, cli, tmp_path):
    _, path = settled
    out = tmp_path / "p.csv"
    res = cli("probes", path, "--csv", out)
    assert res.exit_code == 0, res.output
    assert "side" in res.output and "gauge" in res.output
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], np.array(rows[1:], float)
    with open_run(path) as run:
        pr = run.probes()
    assert head[:2] == ["time [s]", "step"]
    np.testing.assert_array_equal(body[:, 0], pr["time"])
    np.testing.assert_array_equal(body[:, head.index("side [Pa]")], pr["items"]["side"]["data"])
    np.testing.assert_array_equal(body[:, head.index("wall_x [N/m]")],
                                  pr["items"]["wall"]["data"][:, 0])
    np.testing.assert_array_equal(body[:, head.index("level [m]")], pr["items"]["level"]["data"])


def test_plot_with_measured_data(settled, cli, tmp_path):
    _, path = settled
    cmp = tmp_path / "measured.csv"
    cmp.write_text("# a sensor\ntime,side\n0.0,1471.5\n0.02,1471.5\n")
    png = tmp_path / "p.png"
    res = cli("probes", path, "--plot", png, "--compare", cmp)
    assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = tmp_path / "bad.csv"
    bad.write_text("t,side\n0,1\n")
    res = cli("probes", path, "--plot", png, "--compare", bad)
    assert res.exit_code == 2 and "no 'time' column" in res.output, res.output


def test_a_file_without_probes_reads_and_says_so(tmp_path, cli):
    from sphsim.io.writer import Writer

    sc = parse_scene(toml_text(tank(time={"duration": 0.002})), "plain.toml")
    sim = Simulation(sc)
    assert sim.probes is None  # nothing sampled, nothing compiled
    path = tmp_path / "plain.h5"
    w = Writer.create(path, sim)
    sim.run(w)
    w.close("complete", "", sim)
    with open_run(path) as run:
        pr = run.probes()
        assert run.n_frames > 0
    assert pr["items"] == {} and pr["time"].size == 0
    res = cli("probes", path)
    assert res.exit_code == 2 and "holds no probes" in res.output
    assert "Traceback" not in res.output


BAD = [
    ({"probe": [{"at": [0.1, 0.1]}]}, "[[probe]] #0 name: missing"),
    ({"probe": [{"name": "a", "at": [0.1, 0.1], "where": 1}]}, "[[probe]] #0 where: unknown key"),
    ({"probe": [{"name": "a", "at": [0.1]}]}, "[[probe]] #0 at: expected a list of 2"),
    ({"probe": [{"name": "a", "at": [0.1, 0.9]}]}, "[[probe]] #0 at: at[1] = 0.9 m is outside"),
    ({"probe": [{"name": "a", "at": [0.1, 0.1], "field": "temperature"}]},
     "[[probe]] #0 field: 'temperature' is not allowed"),
    ({"probe": [{"name": "a", "at": [0.1, 0.1], "field": "velocity_z"}]},
     "[[probe]] #0 field: 'velocity_z' does not exist in a 2D scene"),
    ({"probe": [{"name": "a b", "at": [0.1, 0.1]}]}, "[[probe]] #0 name: 'a b' is not a usable"),
    ({"probe": [{"name": "time", "at": [0.1, 0.1]}]}, "[[probe]] #0 name: 'time' is reserved"),
    ({"probe": [{"name": "a", "at": [0.1, 0.1]}], "gauge": [{"name": "a", "at": [0.1, 0.0]}]},
     "[[gauge]] #0 name: 'a' is also the name of [[probe]] #0"),
    ({"gauge": [{"name": "g", "at": [0.7, 0.0]}]}, "[[gauge]] #0 at: at[0] = 0.7 m is outside"),
    ({"force": [{"name": "f", "lo": [0.6, 0.0], "hi": [0.6, 0.0]}]},
     "[[force]] #0: lo = [0.6, 0.0] and hi = [0.6, 0.0] must be equal on exactly one axis"),
    ({"force": [{"name": "f", "lo": [0.3, 0.0], "hi": [0.3, 0.2]}]},
     "[[force]] #0 lo: the patch lies at 0.3 m on axis 0, not on a wall"),
    ({"force": [{"name": "f", "lo": [0.6, 0.2], "hi": [0.6, 0.1]}]},
     "[[force]] #0 hi: on axis 1 the patch 0.2..0.1 m must run upwards"),
    ({"probes": {"rate": -1.0}}, "[probes] rate: -1 is out of range"),
    ({"probes": {"rate": 10.0, "every": 2}}, "[probes] every: unknown key"),
    ({"domain": {"hi": [W, 0.6], "periodic": [True, False]},
      "probe": [{"name": "a", "at": [0.1, 0.1]}]}, "not supported with periodic axes"),
]


@pytest.mark.parametrize("extra, message", BAD, ids=[m[:40] for _, m in BAD])
def test_bad_probe_tables_are_refused_naming_the_key(extra, message):
    with pytest.raises(SceneError) as e:
        parse_scene(toml_text(tank(**extra)), "bad.toml")
    assert message in str(e.value), str(e.value)
    assert "\n" not in str(e.value)


def test_a_bad_probe_table_exits_2_without_a_traceback(tmp_path, cli):
    scene = tmp_path / "bad.toml"
    scene.write_text(toml_text(tank(probe=[{"name": "p", "at": [0.1, 2.0]}])))
    res = cli("run", scene, "--out", tmp_path / "o.h5", "-q")
    assert res.exit_code == 2, res.output
    assert "[[probe]] #0 at" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o.h5").exists()


def test_resume_keeps_the_samples_up_to_its_checkpoint(tmp_path, cli):
    """A run stopped after its first frames and resumed has each sample time once, in
    order, and the same samples as the run straight through (the state is bit for bit)."""
    t = tank(**PROBES)
    t["time"] = {"duration": 0.02}  # (no settling: the probes move)
    # stopped past the first frame after t = 0 (step 97), so it resumes from t = 0.01
    full, part = straight_and_resumed(cli, t, tmp_path, 150)
    with open_run(full) as a, open_run(part) as b:
        pa, pb = a.probes(), b.probes()
    assert np.all(np.diff(pb["time"]) > 0)
    np.testing.assert_array_equal(pa["time"], pb["time"])
    for name in pa["items"]:
        np.testing.assert_array_equal(pa["items"][name]["data"], pb["items"][name]["data"])
    assert math.isfinite(pa["items"]["side"]["data"][-1])


def test_the_pass_equals_a_brute_force_sum_while_the_particles_move():
    """Mid-collapse, between list builds (the particles have moved since the grid was made,
    and then all of them a third of h more),
    the pass's sums at points across the tank, on walls and in corners (the tables' points
    and a grid), equal the sums over
    every particle and its mirror images across the walls within h (numpy, float64)."""
    from sphsim.physics.kernels import KERNELS

    t = tank(time={"duration": 1.0})
    t["block"] = [{"lo": [0.0, 0.0], "hi": [0.2, 0.3]}]
    t["probe"] = [{"name": f"p{i}", "at": at} for i, at in enumerate(
        [[0.0, 0.0], [0.05, 0.0], [0.1, 0.1], [0.0, 0.2], [0.25, 0.005], [0.6, 0.0],
         [0.15, 0.31]])]
    sim = Simulation(parse_scene(toml_text(t), "collapse.toml"))
    sim.run(max_steps=300)
    s = sim.stepper
    while s.moved2 == 0.0 or s.stale:  # a step between builds, the particles moved
        sim.advance()
    # and all of them by a further (0.3, -0.2) h, as a fluid moving together may before its
    # lists are rebuilt (Stepper.note_motion's second bound)
    shift = np.array([0.3, -0.2]) * sim.h
    s.pos[:, :s.n] += shift[:, None].astype(s.dtype)
    s.moved2 = (math.sqrt(s.moved2) + float(np.hypot(*shift))) ** 2
    pr = sim.probes
    # the tables' points, and a grid over the water (some next to a cell's faces)
    xs, ys = np.meshgrid(np.linspace(0, W, 45), np.linspace(0, 0.35, 27))
    grid = np.stack([xs.ravel(), ys.ravel(), 0 * xs.ravel()], 1)
    pr.points = np.concatenate([pr.points, grid])
    pr.sums = np.zeros((len(pr.points), pr.sums.shape[1]))
    pr.sample(s, sim.time, sim.steps)
    n, h = s.n, sim.h
    pos, rho, p = s.pos[:, :n].T.astype(float), s.rho[:n].astype(float), s.prs[:n].astype(float)
    m = sim.scene["fluid.mass"]
    k = KERNELS["wendland"]
    lo, hi = np.zeros(2), np.array([W, 0.6])
    for q, x in enumerate(pr.points[:, :2]):
        images = [x]
        walls = np.where(x - lo < hi - x, lo, hi)
        near = [a for a in range(2) if abs(x[a] - walls[a]) < h]
        for sub in ([0], [1], [0, 1]):
            if all(a in near for a in sub):
                y = x.copy()
                y[sub] = 2 * walls[sub] - y[sub]
                images.append(y)
        s0 = sp = s0r = 0.0
        for i, y in enumerate(images):
            r = np.sqrt(((pos - y) ** 2).sum(1))
            w = np.where(r < h, k.constant(2, h) * np.clip(1 - r / h, 0, None) ** 4 *
                         (1 + 4 * r / h), 0.0) * m / rho
            s0 += w.sum()
            sp += (w * p).sum()
            s0r += w.sum() if i == 0 else 0.0
        got = pr.sums[q]
        assert got[0] == pytest.approx(s0, rel=1e-5, abs=1e-9), q
        assert got[1] == pytest.approx(sp, rel=1e-5, abs=1e-6), q
        assert got[3] == pytest.approx(s0r, rel=1e-5, abs=1e-9), q
