"""The bench plots (sphsim/bench/speed.py) on synthetic rows: the fit's label matches its
axis, the stacked phases come with the real step, log axes carry enough labels, and a
Pareto front of one point (the --quick sweep) is drawn."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from sphsim.bench import speed  # noqa: E402
PHASES = speed.PHASES


def speed_rows():
    rows = []
    for n in (1e4, 3e4, 1e5, 3e5):
        ms = 1e-4 * n ** 0.9
        row = dict(particles=n, threads=2, ms_per_step=ms, steps_per_s=1e3 / ms, ms_min=0.9 * ms,
                   ms_max=1.1 * ms)
        row.update({f"{k}_ms": 0.2 * ms for k in PHASES})  # timed apart: more than the step
        row["output_ms"] = 5.0
        rows.append(row)
    return rows


def labels(axis):
    return [t.get_text() for t in axis.get_majorticklabels() if t.get_text()
            and axis.axes.get_xlim()[0] <= t.get_position()[0] <= axis.axes.get_xlim()[1]]


def test_the_speed_plot_labels_its_fit_for_its_axis_and_shows_the_real_step():
    fig = speed.speed_figure(speed_rows(), {"2": {"p": 0.9}}, "t")
    a1, a2 = fig.axes[:2]
    texts = [t.get_text() for t in a1.texts]
    assert texts == ["steps/s ~ N^-0.90 (ms/step ~ N^0.90)"]
    assert a1.get_ylabel().startswith("steps / s")
    fig.canvas.draw()
    assert len(labels(a1.xaxis)) >= 4  # 1e4, 2e4, 5e4, 1e5, ... not just 1e4 and 1e5
    names = [line.get_label() for line in a2.get_lines()]
    assert names == ["production step (fused passes)"]
    np.testing.assert_allclose(a2.get_lines()[0].get_ydata(), [r["ms_per_step"] for r in speed_rows()])
    legend = [t.get_text() for t in a2.get_legend().get_texts()]
    assert "output" not in " ".join(legend) and "density (timed apart)" in legend


def test_a_pareto_front_of_one_point_is_drawn():
    rows = [dict(point="defaults", knob="defaults", value="", wall_s=2.0, score=1.0, pareto=True),
            dict(point="time.cfl=0.5", knob="time.cfl", value="0.5", wall_s=1.0, score=1.5,
                 pareto=True),
            dict(point="fluid.spacing=x2", knob="fluid.spacing", value="x2", wall_s=3.0,
                 score=2.0, pareto=False)]
    fig = speed.accuracy_figure(rows, [], "quick")
    front = [line for line in fig.axes[0].get_lines() if line.get_label() == "Pareto front"]
    assert len(front) == 1
    x = front[0].get_xdata()
    assert len(x) == 3 and x[0] == 1.0 and x[-1] > 3.0  # the two front points, to the right edge
    rows[0]["pareto"] = False
    fig = speed.accuracy_figure(rows, [], "quick")
    front = [line for line in fig.axes[0].get_lines() if line.get_label() == "Pareto front"][0]
    assert len(front.get_xdata()) == 2  # one point, still a visible line
