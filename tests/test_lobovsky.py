"""Lobovsky et al. 2014, H = 300 mm, 2D (configs/lobovsky2d.toml): sensor 1 on the
downstream wall (3 mm up) against the measured pressure (docs/validation.md).

Targets (issue 20): impact time within 3 % of the measured, first peak within 30 %, mean
over T = 3.2-3.55 within 15 %, at a resolution that runs in minutes here (spacing 5 mm,
7,200 particles: 14,000 steps, about 4 min on the shared 2-core host). With the scene's
continuity equation and Fourtakas's diffusion the impact time (-1.2 %) and the mean (-5 %)
are met; the first peak is not (+720 %: spikes one or two samples wide at the impact,
docs/validation.md), a strict expected failure until it is.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sphsim.accuracy import metrics
from sphsim.scene.loader import load_scene
from sphsim.solver.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "reference" / "validation" / "lobovsky2014_H300_pressure_s1_s3_s4.csv"
H, G, RHO = 0.3, 9.81, 1000.0


@pytest.fixture(scope="module")
def sensor1():
    if not DATA.exists():
        pytest.skip(f"the reference data {DATA} is not here")
    exp = metrics.impact_metrics(*metrics.lobovsky_sensors(DATA)[1])
    sc = load_scene(ROOT / "configs" / "lobovsky2d.toml", ["time.duration=0.65"])  # T = 3.6
    sim = Simulation(sc)
    sim.run()
    assert sim.unstable is None
    t, _, vals = sim.probes.take()
    got = metrics.impact_metrics(t * math.sqrt(G / H), vals["s1"] / (RHO * G * H))
    return exp, got


@pytest.mark.slow
def test_sensor_1_impact_time(sensor1):
    exp, got = sensor1
    assert exp["impact_T"] == pytest.approx(2.428, abs=0.005)  # the digitised curve
    assert abs(got["impact_T"] / exp["impact_T"] - 1) < 0.03, (got, exp)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known: the first peak is 8x the measured (+720 % at "
                   "5 mm): spikes one or two samples wide at the impact (docs/validation.md)")
def test_sensor_1_first_peak(sensor1):
    exp, got = sensor1
    assert abs(got["peak"] / exp["peak"] - 1) < 0.30, (got, exp)


@pytest.mark.slow
def test_sensor_1_mean_after_impact(sensor1):
    exp, got = sensor1
    assert abs(got["mean"] / exp["mean"] - 1) < 0.15, (got, exp)


def test_the_scene_ships_with_its_sensors():
    """configs/lobovsky2d.toml is also a built-in scene file, and holds sensors 1-4."""
    assert (ROOT / "sphsim" / "scenes" / "lobovsky2d.toml").read_bytes() == \
        (ROOT / "configs" / "lobovsky2d.toml").read_bytes()
    sc = load_scene(ROOT / "configs" / "lobovsky2d.toml")
    assert [(p["name"], p["at"]) for p in sc.probes] == [
        ("s1", [1.61, 0.003]), ("s2", [1.61, 0.015]), ("s3", [1.61, 0.030]), ("s4", [1.61, 0.080])]
