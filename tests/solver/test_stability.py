"""Stability at the extremes (docs/stability.md; the full map: benchmarks/stability_map.py).

Every run here must end one of two ways: it runs to the end without creating
energy (total kinetic + potential + elastic energy grows by < 5 % of its start),
or the stability watch stops it with a clear message (step, time, cause,
particle ids, hint) and the output keeps every frame up to then plus the
failing state. Never a silent explosion, never a particle outside the domain
(checked after every step), never a hang (every run here has a bounded number of
steps: the adaptive step stops the run when it would fall below time.dt_min).

Base scene: the Martin & Moyce 2D column at a/10 (200 particles), a violent
free-surface flow, run for 0.15 s (the front has run 3 column widths).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import CONFIGS, read_frames, small_scene, status_of, toml_text
from sphsim.accuracy import metrics
from sphsim.errors import UnstableError
from sphsim.io.writer import Writer
from sphsim.scene.loader import load_scene, parse_scene
from sphsim.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("one_thread")

A = 0.05715
S = A / 10
H = 2.5 * S
C = 15.0
DT_CFL1 = 0.5 * H / C  # the sound limit at CFL number 1; the adaptive default uses 0.25 of it
VREF = math.sqrt(2 * 9.81 * 2 * A)
ENERGY_TOL = 0.05


def column(*overrides, duration=0.15):
    return load_scene(CONFIGS / "martin_moyce_2d.toml",
                      [f"fluid.spacing={S!r}", f"time.duration={duration!r}", *overrides])


def checked_run(sc, writer=None, max_steps=None):
    """Run sc, checking after every step that every particle is inside the domain
    and finite. Returns dict(outcome="stable"|"stopped", steps, energy_growth,
    message, sim)."""
    sim = Simulation(sc)
    lo, hi = np.array(sc["domain.lo"]), np.array(sc["domain.hi"])
    rec = metrics.Recorder(sim, every=0.0)

    def prog(s):
        x = np.asarray(s.field("position"), float)
        assert np.all(np.isfinite(x)), f"non-finite position at step {s.steps} unnoticed"
        assert np.all((x >= lo) & (x <= hi)), f"a particle left the domain at step {s.steps}"
        rec(s)

    out = dict(outcome="stable", message="", sim=sim)
    try:
        if sim.steps == 0:  # densities of the initial state, for E(0)
            sim.stepper.neighbour_pass()
            rec.sample(sim)
        sim.run(writer=writer, progress=prog, max_steps=max_steps)
    except UnstableError as e:
        out.update(outcome="stopped", message=str(e))
    E = np.asarray(rec.E)
    out["steps"] = sim.steps
    out["energy_growth"] = float((E.max() - E[0]) / abs(E[0])) if E.size else 0.0
    return out


def assert_clear_stop(r):
    msg = r["message"]
    assert r["outcome"] == "stopped"
    for part in ("unstable at step", "t = ", "particle ids", "Hint:"):
        assert part in msg, msg
    u = r["sim"].unstable
    assert u["count"] > 0 or "collapsed" in msg or "total energy" in msg
    assert u["step"] == r["steps"]


def assert_stable(r):
    assert r["outcome"] == "stable", r["message"]
    assert r["energy_growth"] < ENERGY_TOL, r["energy_growth"]


# ---------------------------------------------------------------------------
# time step


@pytest.mark.parametrize("factor", [0.25, 1.0, 2.0, 10.0])
def test_fixed_dt_from_inside_to_ten_times_beyond_the_cfl_limit(factor):
    """Up to CFL number 1 ((h/2)/c, four times the adaptive default) the column runs
    without creating energy; beyond it the watch stops the run within a few steps
    (measured: at 2x after 64 steps, at 10x after 3)."""
    r = checked_run(column(f"time.dt={factor * DT_CFL1!r}"))
    if factor <= 1.0:
        assert_stable(r)
    else:
        assert_clear_stop(r)
        assert r["steps"] < 200


def test_adaptive_stepping_is_stable_where_fixed_steps_are_not_and_what_it_costs():
    """time.dt = 0 takes the CFL step (0.25 (h/2)/(c + |v|), the force and viscous
    limits): stable where a fixed step of 2x the sound limit fails; it costs about
    as many steps as a fixed step of 0.25 (h/2)/c (measured 2,778 against 2,520 for
    0.3 s: the flow speed and the force limit shorten some steps)."""
    adaptive = checked_run(column())
    assert_stable(adaptive)
    fixed = checked_run(column(f"time.dt={2.0 * DT_CFL1!r}"))
    assert fixed["outcome"] == "stopped"
    n_fixed_quarter = math.ceil(0.15 / (0.25 * DT_CFL1))
    assert 0.8 * n_fixed_quarter < adaptive["steps"] < 2.0 * n_fixed_quarter, adaptive["steps"]


def test_unstable_run_keeps_every_frame_and_the_failing_state(tmp_path):
    sc = column(f"time.dt={2.0 * DT_CFL1!r}", "output.interval=0.01")
    out = tmp_path / "u.h5"
    sim = Simulation(sc)
    w = Writer.create(out, sim, overwrite=True)
    with pytest.raises(UnstableError):
        sim.run(w)
    w.close("unstable", sim.unstable["message"], sim)
    frames = read_frames(out)
    st = status_of(out)
    assert st["state"] == "unstable" and st["failed_frame"] == len(frames) - 1
    assert len(frames) >= 2
    for f in frames[:-1]:  # every regular frame is intact
        assert np.all(np.isfinite(f["position"])) and len(f["position"]) == 200
    assert frames[-1]["step"] == sim.steps  # the failing state, as it was


# ---------------------------------------------------------------------------
# stiffness and viscosity


@pytest.mark.parametrize("factor", [0.3, 100.0])
def test_sound_speed_far_below_and_far_above_the_flow_speed(factor):
    """c = 0.3 sqrt(2 g H) is a gas, not a liquid: it runs (adaptive steps follow
    the flow speed) or the watch stops it; c = 100 sqrt(2 g H) is stiff and stable
    (adaptive steps shrink with 1/c)."""
    r = checked_run(column(f"eos.sound_speed={factor * VREF!r}"))
    if factor >= 1:
        assert_stable(r)
    elif r["outcome"] == "stopped":
        assert_clear_stop(r)
    else:
        assert r["energy_growth"] < ENERGY_TOL


@pytest.mark.parametrize("nu", [0.0, 1.0])
def test_viscosity_from_zero_to_huge(nu):
    """nu = 0 (no dissipation at all) and nu = 1 m^2/s (a million times water: the
    adaptive step follows the viscous limit 0.25 (h/2)^2 / nu)."""
    r = checked_run(column(f"viscosity.nu={nu!r}", duration=0.05))
    assert_stable(r)


def test_huge_viscosity_with_a_fixed_sound_step_is_stopped():
    """A fixed step at the sound limit with nu = 1 m^2/s is 100x the explicit
    viscous limit: the watch must stop it."""
    r = checked_run(column("viscosity.nu=1.0", f"time.dt={0.25 * DT_CFL1!r}", duration=0.05))
    assert_clear_stop(r)


def test_mueller_viscosity_huge_epsilon_is_stable_with_adaptive_steps():
    r = checked_run(column("viscosity.model='mueller'", "viscosity.nu=0.0",
                           "viscosity.epsilon=100.0", duration=0.05))
    assert_stable(r)


def test_energy_creating_scheme_is_stopped_by_the_energy_watch():
    """Mueller's spiky gradient with poly6 densities is not energy-consistent: the
    column gains energy without ever exceeding the speed or density limits (it ran
    to the end +156 % before the energy watch). The watch now stops it. (Without the
    artificial viscosity, whose dissipation hides some of it.)"""
    r = checked_run(column("kernel.density='poly6'", "kernel.gradient='spiky'",
                           "fluid.h_ratio=2.0", "viscosity.alpha=0"))
    assert_clear_stop(r)
    assert "total energy" in r["message"] and "creating energy" in r["message"]
    # switched off, the same run goes to the end with the energy created
    r = checked_run(column("kernel.density='poly6'", "kernel.gradient='spiky'",
                           "fluid.h_ratio=2.0", "watch.max_energy_growth=0", "viscosity.alpha=0"))
    assert r["outcome"] == "stable" and r["energy_growth"] > 0.25


# ---------------------------------------------------------------------------
# tightly packed starts


@pytest.mark.parametrize("f", [0.9, 0.5])
def test_tightly_packed_start(f):
    """Particles of the rest mass rho0 s^2 placed f s apart (the start is 1/f^2 too
    dense): the stored elastic energy turns into motion, but energy is not created;
    at f = 0.5 (4 rho0) the density watch stops it at once."""
    r = checked_run(column(f"fluid.spacing={f * S!r}", f"fluid.h={H!r}",
                           f"fluid.mass={1000.0 * S * S!r}", "fluid.rest_density=1000.0",
                           duration=0.05))
    if f >= 0.8:
        assert_stable(r)
    else:
        assert_clear_stop(r)
        assert "density above the limit" in r["message"]


# ---------------------------------------------------------------------------
# particle count and degenerate input


def box(dim=2, **changes):
    t = small_scene(dim)
    for k, v in changes.items():
        table, key = k.split("__")
        if table == "block":
            t["block"][0][key] = v
        else:
            t.setdefault(table, {})[key] = v
    return parse_scene(toml_text(t), "<box>")


def test_one_particle_falls_and_rests_on_the_floor():
    s = 0.02
    sc = box(block__lo=[0.19, 0.19], block__hi=[0.19 + s, 0.19 + s], time__duration=0.5)
    r = checked_run(sc)
    assert r["sim"].n == 1
    assert r["outcome"] == "stable"
    y = float(r["sim"].field("position")[0, 1])
    assert 0.0 <= y < 0.19  # it fell, and the floor held it


def test_two_particles_at_the_same_position():
    """Coincident particles: no NaN (r = 0 is handled), they push apart or the watch
    stops the run; nothing leaves the domain."""
    sc = box(block__lo=[0.1, 0.1], block__hi=[0.14, 0.12], time__duration=0.05)
    sim = Simulation(sc)
    st = sim.stepper
    assert st.n == 2
    st.pos[:, 1] = st.pos[:, 0]  # the second particle exactly on the first
    lo, hi = np.array(sc["domain.lo"]), np.array(sc["domain.hi"])
    try:
        for _ in range(200):
            sim.advance()
            x = sim.field("position")
            assert np.all(np.isfinite(x)) and np.all((x >= lo) & (x <= hi))
    except UnstableError as e:
        assert "particle ids" in str(e)


def test_all_particles_in_one_grid_cell():
    """16 particles packed into 0.02 m, inside one grid cell (cells are at least
    h / 2 = 0.025 m): a 9 rho0 start. The watch stops it at the first step (the
    pressure flings them apart faster than 3 c)."""
    sc = box(block__lo=[0.1, 0.1], block__hi=[0.18, 0.18], time__duration=0.02)
    sim = Simulation(sc)
    st = sim.stepper
    assert st.n == 16
    g = 0.1 + (np.arange(4) + 0.5) * 0.005
    X, Y = np.meshgrid(g, g)
    st.pos[0, :16], st.pos[1, :16] = X.ravel(), Y.ravel()
    with pytest.raises(UnstableError, match="(speed|density) above the limit"):
        sim.run()
    assert sim.steps == 1 and sim.unstable["count"] == 16


def test_block_touching_every_wall():
    """A block filling the domain corner to corner: ghosts on every side."""
    sc = box(block__lo=[0.0, 0.0], block__hi=[0.4, 0.3], time__duration=0.05)
    assert_stable(checked_run(sc))


def test_particles_faster_than_one_cell_per_step():
    """A block thrown at the wall at 3 cells per step (fixed dt): it is clamped
    inside the domain, then the watch stops it or it bounces without gaining energy."""
    h = 2.5 * 0.02
    dt = 1e-3
    v = 3 * h / dt  # 150 m/s: 3 cells per step, far above 3 c = 60 m/s
    sc = box(block__velocity=[v, 0.0], time__dt=dt, time__duration=0.02)
    r = checked_run(sc)
    assert_clear_stop(r)  # the speed watch (3 c) catches it at the first step
    assert "speed above the limit" in r["message"]
    sc = box(block__velocity=[v, 0.0], time__dt=dt, time__duration=0.02,
             watch__max_speed=100.0, eos__sound_speed=200.0)
    r = checked_run(sc)  # allowed by the watch: clamped inside, energy not created
    assert r["outcome"] == "stopped" or r["energy_growth"] < ENERGY_TOL


def test_memory_follows_the_particles_not_the_empty_domain():
    """The same block in a 1 m box and in a 1 km box: the solver allocates the same."""
    small = Simulation(box(domain__hi=[1.0, 1.0]))
    big = Simulation(box(domain__hi=[1000.0, 1000.0]))
    assert big.stepper.bytes_allocated() == small.stepper.bytes_allocated()
    assert big.stepper.bytes_allocated() < 2**20
    big3 = Simulation(box(3, domain__hi=[1000.0, 1000.0, 1000.0]))
    assert big3.stepper.bytes_allocated() < 4 * 2**20
    r = checked_run(box(domain__hi=[1000.0, 1000.0], time__duration=0.01))
    assert_stable(r)


def test_a_domain_of_one_cell():
    """A domain no wider than h on every axis: one grid cell, every particle a
    neighbour of every other."""
    s = 0.02
    sc = box(domain__hi=[2.4 * s, 2.4 * s], block__lo=[0.0, 0.0], block__hi=[2 * s, 2 * s],
             time__duration=0.02)
    sim = Simulation(sc)
    sim.stepper.neighbour_pass()
    assert int(sim.stepper.cells.shape[3]) <= 4
    assert_stable(checked_run(sc))


@pytest.mark.parametrize("n_side", [1, 10, 40])
def test_particle_count_from_one_to_thousands_3d(n_side):
    """The resting 3D tank at 1, 1,000 and 64,000 particles (a short run; the
    1,000,000-particle row is in benchmarks/stability_map.py --huge)."""
    sc = load_scene(CONFIGS / "tank3d.toml", [f"fluid.spacing={0.4 / n_side!r}",
                                               "time.duration=0.002" if n_side > 10 else
                                               "time.duration=0.02"])
    r = checked_run(sc)
    assert r["sim"].n == n_side**3
    assert_stable(r)
