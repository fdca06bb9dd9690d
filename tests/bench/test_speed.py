"""`sphsim bench`: the range parser, the resizing, the timing bookkeeping (every
phase timed, phase sums against the whole step), the CSV / JSON columns
against docs/benchmarks.md, and a short `--accuracy --quick` run.

No timing thresholds: the machine is shared. The scenes are the small 2D scene
of conftest (the choices of configs/tank2d.toml), so the compiled passes are
shared with the accuracy run and the other tests.
"""

from __future__ import annotations

import csv
import json
import math
import re

import numpy as np
import pytest

from conftest import ROOT, small_scene, write_scene
from sphsim.bench import speed as bench
from sphsim.bench.speed import RangeError, parse_counts

DOCS = ROOT / "docs" / "benchmarks.md"


# ---------------------------------------------------------------------------
# ranges


@pytest.mark.parametrize("text, expected", [
    ("500..10000", list(range(500, 10001, 500))),
    ("500..2500:1000", [500, 1500, 2500]),
    ("500..2600:1000", [500, 1500, 2500]),
    ("1e3..1e6*10", [1000, 10_000, 100_000, 1_000_000]),
    ("1k..1M*10", [1000, 10_000, 100_000, 1_000_000]),
    ("1000..8000*2", [1000, 2000, 4000, 8000]),
    ("10k", [10_000]),
    ("2.5k,1M,500", [500, 2500, 1_000_000]),
    ("500, 500..1000", [500, 1000]),
    ("7..7", [7]),
    ("1E4", [10_000]),
])
def test_parse_counts_good(text, expected):
    assert parse_counts(text) == expected


@pytest.mark.parametrize("text", ["10000..500", "0..10", "abc", "", "1.5", "500..1000:0",
                                  "1e3..1e6*1", "1e3..1e6*x", "500,,1000", "-5", "1e3..", "..10",
                                  "1e99"])
def test_parse_counts_bad(text):
    with pytest.raises(RangeError):
        parse_counts(text)


@pytest.mark.parametrize("text", ["10000..500", "0..10", "abc"])
def test_bad_range_is_one_clear_line(cli, text):
    r = cli("bench", "--particles", text)
    assert r.exit_code == 2
    assert "Traceback" not in r.output
    errors = [line for line in r.output.splitlines() if line.startswith("Error")]
    assert len(errors) == 1 and "--particles" in errors[0]


def test_resize_keeps_spacing_h_and_shape():
    from sphsim.scene.loader import load_scene

    base = load_scene(None)
    for n in (500, 2500, 10_000, 100_000):
        sc, exact = bench.resize_scene(base, n)
        assert abs(exact - n) <= 0.05 * n
        assert exact == bench.scene_count(sc)
        assert sc["fluid.spacing"] == base["fluid.spacing"] and sc["fluid.h"] == base["fluid.h"]
        lo, hi = np.array(sc.blocks[0]["lo"]), np.array(sc.blocks[0]["hi"])
        dom = np.array(sc["domain.hi"]) - np.array(sc["domain.lo"])
        # the tower / domain shape of the paper's dam break stays (x and z scale alike,
        # y within the fine-tuning factor)
        np.testing.assert_allclose(dom / (hi - lo), [3.0, 1.6, 1.0], rtol=1e-9)
        assert (hi - lo)[1] / (hi - lo)[0] == pytest.approx(1.25, rel=0.26)
    sc, exact = bench.resize_scene(base, 10_000)
    assert exact == 10_000 and sc["domain.hi"] == pytest.approx([12.0, 8.0, 4.0])


def test_fit_and_pareto():
    ns = np.array([500, 1000, 4000, 16000])
    assert bench.fit_exponent(ns, 3e-4 * ns**1.5) == pytest.approx(1.5)
    cost = [1, 2, 3, 4, 2]
    err = [5, 3, 4, 1, 3]
    assert bench.pareto_mask(cost, err).tolist() == [True, True, False, True, True]
    assert bench.pareto_mask([1, 2], [float("inf"), 1]).tolist() == [False, True]


# ---------------------------------------------------------------------------
# documented columns


def _doc_columns(tag: str) -> list[str]:
    text = DOCS.read_text()
    m = re.search(rf"<!-- columns:{tag} -->(.*?)<!-- /columns -->", text, re.S)
    assert m, f"docs/benchmarks.md has no <!-- columns:{tag} --> table"
    return re.findall(r"^\|\s*`([^`]+)`", m.group(1), re.M)


def test_documented_columns_are_the_code_columns():
    assert _doc_columns("speed") == bench.columns()
    problems = ["tank2d", "martin_moyce_2d"]
    want = _doc_columns("accuracy")
    per = _doc_columns("accuracy-problem")
    fam = {"tank": _doc_columns("accuracy-tank"), "martin_moyce": _doc_columns("accuracy-mm")}
    for p in problems:
        f = "tank" if p.startswith("tank") else "martin_moyce"
        want += [f"{p}.{c}" for c in per + fam[f] + _doc_columns("accuracy-bookkeeping")]
    assert sorted(want) == sorted(bench.accuracy_columns(problems))


# ---------------------------------------------------------------------------
# a real (short) speed run


def test_untimed_step_is_the_step():
    """The A/B check's clock-free step does exactly what Stepper.step does."""
    from sphsim.scene.loader import parse_scene
    from sphsim.solver.simulation import Simulation
    from conftest import toml_text

    sim = Simulation(parse_scene(toml_text(small_scene(2))))
    sim.advance()
    assert bench.untimed_matches(sim)


def test_speed_run_times_every_phase(in_tmp, cli):
    write_scene("small.toml", small_scene(2))
    r = cli("bench", "--scene", "small.toml", "--particles", "600,1200", "--steps", "10",
            "--repeat", "3", "--threads", "1", "--csv", "out.csv", "--json", "out.json",
            "--plot", "speed.png", "--quiet")
    assert r.exit_code == 0, r.output
    for word in ("ms/step", "steps/s", "growth exponent", "machine:", "JIT"):
        assert word in r.output
    with open("out.csv") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == bench.columns()
        rows = list(reader)
    assert [int(x["particles_requested"]) for x in rows] == [600, 1200]
    doc = json.loads((in_tmp / "out.json").read_text())
    assert doc["columns"] == bench.columns()
    assert all(list(row) == bench.columns() for row in doc["rows"])
    assert {"cpu", "cores", "threads", "numba_version", "numpy_version"} <= set(doc["machine"])
    assert 0 <= doc["machine"]["busy_before"] <= doc["machine"]["cores"]
    assert math.isfinite(doc["fit"]["1"]["p"])
    for row in doc["rows"]:
        assert row["unstable"] == ""
        assert abs(row["particles"] - row["particles_requested"]) <= 0.1 * row["particles_requested"]
        # every phase is timed, in both steps
        for k in bench.PHASES:
            assert row[f"{k}_ms"] > 0, k
        for k in bench.FUSED_PHASES:
            assert row[f"fused_{k}_ms"] > 0, k
        assert row["output_ms_per_frame"] > 0
        # the phases add up to the whole step (the rest: Python between the clock reads)
        assert 0.95 <= row["phase_coverage"] <= 1.0 + 1e-9
        assert 0.95 <= row["fused_coverage"] <= 1.0 + 1e-9
        assert row["phase_sum_ms"] == pytest.approx(sum(row[f"{k}_ms"] for k in bench.PHASES))
        # the A/B check ran (its size is the machine's business: no threshold)
        assert math.isfinite(row["timer_overhead_pct"]) and math.isfinite(row["clock_cost_pct"])
        for k in ("ms_per_step", "steps_per_s", "particle_steps_per_s", "pair_interactions_per_s",
                  "mean_neighbours", "alloc_bytes_per_particle", "rss_mb", "sim_s_per_wall_s"):
            assert row[k] > 0, k
        assert row["ms_min"] <= row["ms_per_step"] <= row["ms_max"]
        assert row["steps_per_s"] == pytest.approx(1e3 / row["ms_per_step"])
    png = in_tmp / "speed.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_busy_cores_counts_another_process_and_not_our_own_work_before():
    """The warning's measure: a process spinning on one core is counted; this process's
    own work a moment before is not (the load average would count both)."""
    import subprocess
    import sys
    import time

    t0 = time.perf_counter()
    x = 0
    while time.perf_counter() - t0 < 1.0:  # our own work, just before
        x += 1
    without = bench.busy_cores(0.5)
    cores = bench.machine_info()["cores"]
    if without > cores - 0.8:
        pytest.skip(f"the machine is saturated ({without:.1f} of {cores} cores busy): no room "
                    "to see one more process")
    spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        with_spin = bench.busy_cores(0.5)
    finally:
        spin.kill()
        spin.wait()
    # the spinner is one core more, give or take what else the machine does (the same in
    # both); a measure that counted our own second of work (the load average) would not
    # tell the two apart
    assert with_spin - without >= 0.5, (without, with_spin)
    assert 0 <= without and with_spin <= cores


def test_default_blocks_last_whole_rebuild_intervals():
    """Without --steps a block is a whole number of the steps a list lasts from the saved
    state (each block starts with a build; a shorter block would count more builds than
    a continuing run), the interval counted here independently by stepping the state."""
    from sphsim.scene.loader import parse_scene
    from conftest import toml_text
    from sphsim.solver.simulation import Simulation

    sc = parse_scene(toml_text(small_scene(2)))
    row = bench.bench_point(sc, 600, steps=None, repeat=1, min_time=1e-4, output_frames=0,
                            overhead=False, phased=False, start_time=0.02)
    life = row["rebuild_interval"]
    assert row["unstable"] == "" and life >= 1 and row["steps"] % life == 0
    assert row["steps"] >= max(life, bench.MIN_BLOCK)
    # the same state stepped again: its second build comes `life` steps after the first
    sim = Simulation(sc)
    while sim.time < row["start_time_s"]:
        sim.advance()
    assert sim.time == row["start_time_s"]
    sim.set_state(sim.get_state())
    st = sim.stepper
    b0, k = st.builds, 0
    while st.builds - b0 < 2:
        sim.advance()
        k += 1
    assert k - 1 == life


def test_csv_to_stdout_keeps_the_table_off_it(in_tmp, cli):
    write_scene("small.toml", small_scene(2))
    r = cli("bench", "--scene", "small.toml", "--particles", "200", "--steps", "2", "--repeat",
            "1", "--threads", "1", "--no-phases", "--no-overhead", "--output-frames", "0",
            "--csv", "-", "--quiet")
    assert r.exit_code == 0, r.output
    lines = r.stdout.strip().splitlines()
    assert lines[0].split(",") == bench.columns() and len(lines) == 2
    assert "ms/step" in r.stderr


# ---------------------------------------------------------------------------
# accuracy


def test_accuracy_quick(in_tmp, cli):
    r = cli("bench", "--accuracy", "--quick", "--duration", "0.05", "--csv", "acc.csv",
            "--json", "acc.json", "--plot", "acc.png", "--quiet")
    assert r.exit_code == 0, r.output
    assert "Pareto" in r.output and "defaults" in r.output
    with open("acc.csv") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    problems = ["tank2d", "martin_moyce_2d"]
    assert reader.fieldnames == bench.accuracy_columns(problems)
    assert rows[0]["point"] == "defaults" and len(rows) >= 3
    for row in rows:
        for p in problems:
            assert float(row[f"{p}.unstable"]) == 0
            assert math.isfinite(float(row[f"{p}.error"])), (row["point"], p)
            assert float(row[f"{p}.wall_s"]) > 0
        assert math.isfinite(float(row["score"]))
    assert float(rows[0]["score"]) == pytest.approx(1.0)
    assert any(row["pareto"] == "True" for row in rows)
    doc = json.loads((in_tmp / "acc.json").read_text())
    assert doc["kind"] == "accuracy" and len(doc["rows"]) == len(rows)
    png = in_tmp / "acc.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_the_accuracy_sweep_moves_every_kernel_choice_away_from_the_defaults():
    # the sweep must cover each density kernel and each gradient the parameter table
    # offers, leaving out (as a point) only the value a scene already uses
    from sphsim.scene.params import PARAMS

    points = bench.accuracy_points(["tank2d"], bench.ACCURACY_KNOBS)
    labels = {p["label"] for p in points}
    choices = {p.name: p for p in PARAMS}
    for key in ("kernel.density", "kernel.gradient"):
        default = choices[key].default
        for c in choices[key].choices:
            assert (f"{key}={c}" in labels) == (c != default), (key, c)
    cfl = choices["time.cfl"].default
    assert f"time.cfl={cfl}" not in labels and "time.cfl=0.1" in labels
