"""The accuracy metrics (sphsim/accuracy/metrics.py) on arrays whose answers are known."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from sphsim.accuracy import metrics


def test_an_exactly_hydrostatic_column_has_no_pressure_error():
    rng = np.random.default_rng(0)
    pos = np.stack([rng.uniform(0, 1, 500), rng.uniform(0, 0.5, 500)], 1)
    rho0, g, H = 1000.0, 9.81, 0.5
    p = rho0 * g * (H - pos[:, 1])
    e = metrics.hydrostatic_pressure_error(pos, p, rho0, g, H, H)
    assert e["p_rms"] == pytest.approx(0.0, abs=1e-15) and e["p_bottom"] == pytest.approx(0.0, abs=1e-15)
    # 1 % too much at every depth: the bands' mean error grows with depth
    e = metrics.hydrostatic_pressure_error(pos, 1.01 * p, rho0, g, H, H)
    means = [e[f"p_band{k}_mean"] for k in range(4)]
    assert np.all(np.diff(means) > 0) and 0.008 < means[-1] <= 0.01


def test_time_means_follow_the_particles_by_id():
    mean = metrics.TimeMean(("pressure",), start=0.5)
    ids = np.arange(4)
    for t, order, p in ((0.4, [0, 1, 2, 3], [9, 9, 9, 9]),  # before the start: not counted
                        (0.5, [3, 2, 1, 0], [30, 20, 10, 0]),
                        (0.6, [1, 0, 3, 2], [11, 1, 31, 21])):
        sim = SimpleNamespace(time=t, field=lambda name, o=order, p=p: np.asarray(o if name == "id" else p, float))
        mean(sim)
    assert mean.samples == 2
    # the mean of particle k is 10 k + 0.5, returned in the order asked for
    np.testing.assert_allclose(mean.values("pressure", [2, 0, 3, 1]), [20.5, 0.5, 30.5, 10.5])
    np.testing.assert_allclose(mean.values("pressure", ids), [0.5, 10.5, 20.5, 30.5])


def test_drift_matches_particles_by_id_and_takes_the_periodic_image():
    pos0 = np.array([[0.1, 0.5], [0.9, 0.5]])
    pos = np.array([[0.05, 0.5], [0.1, 0.5]])  # particle 1 moved across x = 1 (periodic)
    d = metrics.drift(pos0, [0, 1], pos[::-1], [1, 0], 0.1, periodic_lengths=[1.0, 0.0])
    assert d["drift_max"] == pytest.approx(2.0)  # 0.2 m / 0.1 m spacing (not 8)


def test_the_front_is_the_99th_percentile_near_the_floor_plus_half_a_spacing():
    s = 0.01
    xs = (np.arange(100) + 0.5) * s
    layer = np.stack([xs, np.full(100, 0.5 * s)], 1)
    assert metrics.front_position(layer, s) == pytest.approx(1.0, abs=1e-12)
    high = np.vstack([layer, [[5.0, 0.5]]])  # one particle splashed far ahead, on the floor
    assert metrics.front_position(high, s) == pytest.approx(1.0, abs=1e-12)
    up = np.vstack([layer, [[5.0, 10 * s]]])  # and one far above the floor: not counted
    assert metrics.front_position(up, s) == pytest.approx(1.0, abs=1e-12)
