"""The continuity equation and density diffusion (density.method, density.diffusion;
physics/diffusion.py, density.continuity_segment): a settled 2D tank (0.6 m x 0.3 m of
water, spacing 0.01 m) read by wall probes.

- Fourtakas et al. 2019's diffusion keeps the column hydrostatic: the probes stay within
  1 % of rho g H of rho0 g depth (the issue's target; measured -0.5 % at mid-depth on the
  side wall, -0.2 % half a spacing above the floor) and still (their spread over the run
  below 0.1 %);
- Molteni & Colagrossi's diffuses the hydrostatic gradient itself: the bottom pressure
  drifts below rho0 g depth (measured -6 % within 0.5 s), the known defect Fourtakas's
  form removes; the test asks for more than 3 %.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import straight_and_resumed, toml_text
from sphsim.errors import SceneError
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation

RHO0, G, H, S = 1000.0, 9.81, 0.3, 0.01


def tank(diffusion: str, **extra) -> dict:
    t = {"scene": {"dim": 2}, "domain": {"hi": [0.6, 0.6]}, "fluid": {"spacing": S},
         "density": {"method": "continuity", "diffusion": diffusion},
         "time": {"duration": 0.5, "settle": 0.5}, "probes": {"rate": 200.0},
         "block": [{"lo": [0.0, 0.0], "hi": [0.6, H]}],
         "probe": [{"name": "side", "at": [0.0, 0.15]}, {"name": "floor", "at": [0.3, 0.0]}]}
    t.update(extra)
    return t


def run_probes(diffusion: str) -> dict:
    sim = Simulation(parse_scene(toml_text(tank(diffusion)), f"tank_{diffusion}.toml"))
    sim.run()
    assert sim.unstable is None
    _, _, vals = sim.probes.take()
    return {k: v for k, v in vals.items()}


def test_fourtakas_keeps_a_tank_hydrostatic():
    p = run_probes("fourtakas")
    scale = RHO0 * G * H
    ref = {"side": RHO0 * G * (H - 0.15), "floor": RHO0 * G * (H - S / 2)}
    for name, v in p.items():
        assert np.abs(v - ref[name]).max() < 0.01 * scale, (name, v.min(), v.max(), ref[name])
        assert v.std() < 0.001 * scale, name


def test_molteni_drifts_at_the_bottom():
    p = run_probes("molteni")
    floor = p["floor"]
    ref = RHO0 * G * (H - S / 2)
    assert floor[len(floor) // 2:].mean() < 0.97 * ref, floor[-5:]


@pytest.mark.parametrize("extra, message", [
    ({"density": {"diffusion": "fourtakas"}}, "[density] diffusion: 'fourtakas' needs the "
                                              "continuity equation"),
    ({"density": {"method": "continuity", "diffusion": "antuono"}},
     "[density] diffusion: 'antuono' is not allowed"),
    ({"density": {"method": "continuity", "delta": 2.0}}, "[density] delta: 2 is out of range"),
    ({"density": {"method": "continuity"}, "domain": {"hi": [0.6, 0.6],
                                                      "periodic": [True, False]}},
     "'continuity' is not supported with periodic axes"),
])
def test_bad_density_tables_are_refused(extra, message):
    t = tank("none")
    t.update(extra)
    t.pop("probe")
    with pytest.raises(SceneError) as e:
        parse_scene(toml_text(t), "bad.toml")
    assert message in str(e.value), str(e.value)


def test_the_densities_do_not_depend_on_the_thread_count():
    """A collapsing column with Fourtakas's diffusion, 300 steps on one thread and on two:
    the same densities and positions bit for bit (the diffusion reads the neighbours'
    densities while the pass advances them chunk by chunk, chunks.py)."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread only")
    t = tank("fourtakas", time={"duration": 1.0})
    t["block"] = [{"lo": [0.0, 0.0], "hi": [0.2, H]}]
    t.pop("probe")
    out = []
    threads = numba.get_num_threads()
    try:
        for k in (1, 2):
            numba.set_num_threads(k)
            sim = Simulation(parse_scene(toml_text(t), "collapse.toml"))
            sim.run(max_steps=300)
            order = np.argsort(sim.field("id"))
            out.append((np.array(sim.field("density"))[order],
                        np.array(sim.field("position"))[order]))
    finally:
        numba.set_num_threads(threads)
    assert np.array_equal(out[0][0], out[1][0])
    assert np.array_equal(out[0][1], out[1][1])
    assert out[0][0].std() > 0  # (the column moves: the densities differ)


def test_a_resumed_continuity_run_equals_the_run_straight_through(tmp_path, cli):
    """The densities are state with the continuity equation: the checkpoint holds them, so
    a run stopped and resumed writes the same frames and probes as one straight through."""
    from sphsim.io.reader import open_run

    t = tank("fourtakas", time={"duration": 0.03}, output={"interval": 0.01})
    t["block"] = [{"lo": [0.0, 0.0], "hi": [0.2, H]}]
    full, part = straight_and_resumed(cli, t, tmp_path, 150)
    with open_run(full) as a, open_run(part) as b:
        assert a.n_frames == b.n_frames == 4
        for k in range(a.n_frames):
            fa, fb = a.frame(k, ("position", "density")), b.frame(k, ("position", "density"))
            assert np.array_equal(fa["density"], fb["density"]), k
            assert np.array_equal(fa["position"], fb["position"]), k
        pa, pb = a.probes(), b.probes()
    np.testing.assert_array_equal(pa["items"]["floor"]["data"], pb["items"]["floor"]["data"])
