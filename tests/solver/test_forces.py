"""Equation of state, pressure and viscosity forces against brute force; momentum
conservation of the internal forces; symmetry of the pair forces.

The scenes keep the fluid far (more than h) from every wall and have no gravity,
so every force is internal: no ghost is within reach and nothing is reflected.
A step with dt = 0 (a dt rule returning 0) computes the accelerations of the
current state without moving it.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import kernel_g, kernel_w, small_scene, toml_text
from sphsim.physics import kernels
from sphsim.physics.viscosity import Mueller
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("one_thread")


def floating_scene(dim, precision="float64", viscosity=None, eos=None, n_side=8, jitter=0.2, seed=1):
    """A jittered block of n_side^dim particles in the middle of a large box, no gravity."""
    t = small_scene(dim)
    s = t["fluid"]["spacing"]
    t["scene"]["precision"] = precision
    t["domain"] = {"lo": [0.0] * dim, "hi": [1.0] * dim}
    t["gravity"] = {"g": [0.0] * dim}
    lo = 0.5 - 0.5 * n_side * s
    t["block"] = [{"lo": [lo] * dim, "hi": [lo + n_side * s] * dim, "jitter": jitter, "seed": seed}]
    if viscosity is not None:
        t["viscosity"] = viscosity
    if eos is not None:
        t["eos"] = eos
    return t


def make_sim(tables, speed=1.0, seed=0):
    sim = Simulation(parse_scene(toml_text(tables), "forces.toml"))
    s = sim.stepper
    rng = np.random.default_rng(seed)
    s.vel[:, : s.n] = rng.normal(0.0, speed, (sim.dim, s.n))
    return sim


def forces_now(sim):
    """Accelerations of the current state (a step with dt = 0); returns (amax2, vmax2)."""
    seen = {}

    def no_time(amax2, vmax2):
        seen["a"], seen["v"] = amax2, vmax2
        return 0.0

    s = sim.stepper
    pos0 = s.pos.copy()
    s.step(no_time)
    # dt = 0 leaves every particle where it was (they only got reordered by cell)
    assert sorted(map(tuple, s.pos[:, : s.n].T)) == sorted(map(tuple, pos0[:, : s.n].T))
    return seen["a"], seen["v"]


def brute_force(sim):
    """(rho, p, acc, scale) from the current (sorted) state by O(N^2) numpy; scale[i] is
    the sum of the magnitudes of the pair terms of particle i (the size of its round-off)."""
    sc, s = sim.scene, sim.stepper
    n, dim = s.n, sim.dim
    x = s.pos[:, :n].T.astype(np.float64)
    v = s.vel[:, :n].T.astype(np.float64)
    h = sc["fluid.h"]
    m = sc["fluid.mass"]
    d = x[:, None, :] - x[None, :, :]
    r2 = np.sum(d * d, axis=-1)
    near = r2 < h * h
    rho = m * np.sum(kernel_w(sc["kernel.density"], dim, h, r2), axis=1)
    rho0 = sc["fluid.rest_density"]
    if sc["eos.model"] == "tait":
        gamma = sc["eos.gamma"]
        p = rho0 * sc["eos.sound_speed"] ** 2 / gamma * ((rho / rho0) ** gamma - 1)
    else:
        p = sc["eos.k"] * (rho - rho0)
    if sc["eos.clamp_negative"]:
        p = np.maximum(p, 0.0)
    pair = near & ~np.eye(n, dtype=bool)
    r = np.sqrt(np.where(pair, r2, 1.0))
    gmag = np.where(pair, kernel_g(sc["kernel.gradient"], sc["kernel.density"], dim, h, r), 0.0)
    inv = 1.0 / (rho[:, None] * rho[None, :])
    # pressure (the forms documented in sphsim/solver/forces.py, both -grad p / rho in the
    # interior): a_i = -sum_j m (p_i / rho_i^2 + p_j / rho_j^2) grad_i W_ij ("variational",
    # the default), or -sum_j m (p_i + p_j) / (rho_i rho_j) grad_i W_ij ("sum")
    if sc["kernel.normalise"]:  # the pressure gradient over its lattice factor (sphsim/physics/kernels.py)
        gmag = gmag / kernels.gradient_lattice_factor(dim, sc["fluid.spacing"], h,
                                                      sc["kernel.density"], sc["kernel.gradient"])
    if sc["forces.pressure"] == "variational":
        q = p / rho**2
        f = m * (q[:, None] + q[None, :]) * gmag / r
    else:
        f = m * (p[:, None] + p[None, :]) * inv * gmag / r
    terms = f[:, :, None] * d
    vij = v[:, None, :] - v[None, :, :]
    alpha, beta = sc["viscosity.alpha"], sc["viscosity.beta"]
    if alpha or beta:
        # Monaghan's artificial viscosity, with the pressure force's gradient: a_i += -sum_j m
        # Pi_ij grad_i W_ij, Pi_ij = (-alpha c mu + beta mu^2) / rho_ij for v_ij . x_ij < 0,
        # mu = h v_ij . x_ij / (r^2 + 0.01 h^2), 1 / rho_ij = (1 / rho_i + 1 / rho_j) / 2
        vr = np.sum(vij * d, axis=-1)
        mu = h * vr / (r * r + 0.01 * h * h)
        pij = np.where(pair & (vr < 0), (-alpha * sc["eos.sound_speed"] * mu + beta * mu * mu)
                       * 0.5 * (1 / rho[:, None] + 1 / rho[None, :]), 0.0)
        terms = terms + (m * pij * gmag / r)[:, :, None] * d
    model = sc["viscosity.model"]
    if model == "morris":
        # the pressure force's gradient (spiky for 'spiky_paper', which is not a gradient), and
        # nu divided by the lattice factor K, so that the term is nu lap(v) on the resting
        # lattice (docstring of sphsim/solver/forces.py)
        gk = "spiky" if sc["kernel.gradient"] == "spiky_paper" else sc["kernel.gradient"]
        nu = sc["viscosity.nu"] / kernels.morris_lattice_factor(
            dim, sc["fluid.spacing"], h, sc["kernel.density"], sc["kernel.gradient"])
        gv = np.where(pair, kernel_g(gk, sc["kernel.density"], dim, h, r), 0.0)
        fv = m * nu * (rho[:, None] + rho[None, :]) * inv * gv * r / (r * r + 0.01 * h * h)
        terms = terms - fv[:, :, None] * vij
    elif model == "mueller":
        eps = sc["viscosity.epsilon"]
        lap = np.where(pair, Mueller.laplacian_constant(dim, h) * (h - r), 0.0)
        terms = terms - (eps * m * inv * lap)[:, :, None] * vij
    acc = terms.sum(axis=1)
    scale = np.abs(terms).sum(axis=1).max(axis=1)
    return rho, p, acc, scale


def paper_scene():
    t = floating_scene(3, precision="float32", viscosity={"model": "mueller", "epsilon": 20.0},
                       eos={"model": "linear", "k": 400.0})
    t["kernel"] = {"density": "paper16", "gradient": "spiky_paper"}
    t["domain"]["walls"] = "reflect"
    return t


CASES = {
    # the compile-time choices of configs/tank2d.toml and tank3d.toml (tait, morris) ...
    "2d-tait-morris": lambda: floating_scene(2, viscosity={"model": "morris", "nu": 0.02}),
    "3d-tait-morris": lambda: floating_scene(3, viscosity={"model": "morris", "nu": 0.02}),
    # ... Mueller's kernels (poly6 densities, spiky gradient) ...
    "3d-poly6-spiky": lambda: dict(floating_scene(3, viscosity={"model": "morris", "nu": 0.02}),
                                   kernel={"density": "poly6", "gradient": "spiky"}),
    # ... of configs/dambreak_paper.toml (the paper's kernels, no clamp, reflecting walls) ...
    "3d-paper-kernels-f32": lambda: paper_scene(),
    # ... and of configs/dambreak.toml (float32, linear EOS, Mueller viscosity)
    "3d-linear-mueller-f32": lambda: floating_scene(
        3, precision="float32", viscosity={"model": "mueller", "epsilon": 20.0},
        eos={"model": "linear", "k": 400.0, "clamp_negative": True}),
    # the vector force block (simd.force8_3d) in float64, with and without viscosity
    "3d-wendland-mueller-f64": lambda: floating_scene(
        3, viscosity={"model": "mueller", "epsilon": 20.0}),
    "3d-wendland-inviscid-f64": lambda: floating_scene(3, viscosity={"model": "none"}),
    # the other pressure form, forces.pressure = "sum" (scalar and vector paths)
    "2d-tait-morris-sum": lambda: dict(floating_scene(2, viscosity={"model": "morris", "nu": 0.02}),
                                       forces={"pressure": "sum"}),
    "3d-wendland-mueller-f64-sum": lambda: dict(
        floating_scene(3, viscosity={"model": "mueller", "epsilon": 20.0}),
        forces={"pressure": "sum"}),
    # the kernels added in the registry (physics/kernels.py), with their own gradients
    "2d-cubic-morris": lambda: dict(floating_scene(2, viscosity={"model": "morris", "nu": 0.02}),
                                    kernel={"density": "cubic"}),
    "3d-cubic-mueller": lambda: dict(
        floating_scene(3, viscosity={"model": "mueller", "epsilon": 20.0}),
        kernel={"density": "cubic"}),
    "2d-wendland-c4-morris": lambda: dict(
        floating_scene(2, viscosity={"model": "morris", "nu": 0.02}),
        kernel={"density": "wendland_c4"}),
    "3d-wendland-c4-none": lambda: dict(floating_scene(3, viscosity={"model": "none"}),
                                        kernel={"density": "wendland_c4"}),
}
# relative round-off allowed against the magnitude of the summed terms: float64 sums of
# ~20-60 terms (fastmath may reorder them) stay within ~1e-14; the float32 state carries
# eps32 = 6e-8 into the densities, and rho^7 in the EOS amplifies that seven-fold
TOL = {"float64": 1e-11, "float32": 2e-4}


@pytest.mark.parametrize("case", sorted(CASES))
def test_density_pressure_and_accelerations_equal_brute_force(case):
    sim = make_sim(CASES[case]())
    amax2, vmax2 = forces_now(sim)
    s, n = sim.stepper, sim.n
    tol = TOL[sim.scene["scene.precision"]]
    rho, p, acc, scale = brute_force(sim)
    np.testing.assert_allclose(s.rho[:n], rho, rtol=tol)
    p_scale = np.abs(p).max()
    assert p_scale > 0  # the jitter must give some positive pressure, or this checks nothing
    np.testing.assert_allclose(s.prs[:n], p, rtol=tol * 10, atol=tol * 10 * p_scale)
    got = s.acc[:, :n].T.astype(np.float64)
    err = np.abs(got - acc).max(axis=1)
    assert np.all(err <= tol * 10 * scale), f"worst relative error {np.max(err / scale):.3g}"
    # the dt rule is handed the largest |a|^2 and |v|^2
    assert amax2 == pytest.approx(np.max(np.sum(got**2, axis=1)), rel=tol * 10)
    vel = s.vel[:, :n].astype(np.float64)
    assert vmax2 == pytest.approx(np.max(np.sum(vel**2, axis=0)), rel=tol * 10)


@pytest.mark.parametrize("case", ["2d-tait-morris", "3d-tait-morris"])
def test_gravity_adds_exactly_g(case):
    t = CASES[case]()
    sim = make_sim(t)
    forces_now(sim)
    a0 = {int(i): a for i, a in zip(sim.field("id"), sim.stepper.acc[:, : sim.n].T.copy())}
    g = [0.3, -9.81, 0.2][: sim.dim]
    t["gravity"] = {"g": g}
    sim = make_sim(t)
    forces_now(sim)
    for i, a in zip(sim.field("id"), sim.stepper.acc[:, : sim.n].T):
        # one float64 addition: rounding of the internal part only
        np.testing.assert_allclose(a - a0[int(i)], g, rtol=1e-12, atol=1e-12 * np.abs(a0[int(i)]).max())


@pytest.mark.parametrize("case", sorted(CASES))
def test_internal_forces_sum_to_zero(case):
    sim = make_sim(CASES[case]())
    forces_now(sim)
    s, n = sim.stepper, sim.n
    ma = sim.scene["fluid.mass"] * s.acc[:, :n].astype(np.float64)
    total = np.abs(ma.sum(axis=1)).max()
    size = np.abs(ma).sum()
    assert size > 0
    # each pair force enters twice with opposite signs; only rounding remains: float64
    # 1e-12 of the total magnitude (observed ~1e-16), float32 ~eps32 per term
    assert total / size < (1e-12 if sim.dtype == np.float64 else 1e-5)


@pytest.mark.parametrize("case", ["2d-tait-morris", "3d-tait-morris"])
def test_momentum_is_conserved_over_50_steps(case):
    sim = make_sim(CASES[case](), speed=0.5)
    s, m = sim.stepper, sim.scene["fluid.mass"]

    def momentum():
        v = s.vel[:, : s.n].astype(np.float64)
        return m * v.sum(axis=1), m * np.abs(v).sum()

    p0, size0 = momentum()
    v0 = dict(zip(sim.field("id").tolist(), sim.field("velocity").copy()))
    for _ in range(50):
        sim.advance()
    p1, size1 = momentum()
    dv = max(np.abs(v - v0[i]).max() for i, v in zip(sim.field("id").tolist(), sim.field("velocity")))
    assert dv > 0.05  # the forces did change the velocities
    # symplectic Euler moves momentum by dt * sum m a, which is round-off; 50 steps of
    # float64 velocity updates keep it within 1e-12 of the total |momentum|
    assert np.abs(p1 - p0).max() / max(size0, size1) < 1e-12
    # and the fluid did move (the test is not vacuous): far from walls, nothing reflected
    lo, hi = np.asarray(sim.scene["domain.lo"]), np.asarray(sim.scene["domain.hi"])
    x = s.pos[:, : s.n].T
    assert np.all(x > lo + sim.h) and np.all(x < hi - sim.h)


def few_particles_scene():
    """Room for a handful of particles; a low rest density so that even two particles
    overlapping have positive pressure (with the clamp, p would be 0 otherwise)."""
    t = floating_scene(3, viscosity={"model": "morris", "nu": 0.02}, n_side=2, jitter=0.0)
    t["fluid"].update(mass=0.0156, rest_density=150.0)  # one particle alone: rho = 196 kg/m^3
    return t


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.floats(0.0, 0.999),
       st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6))
def test_a_pair_force_is_equal_and_opposite(direction, frac, velocities):
    # two particles alone in the box, closer than h: a_0 = -a_1 (equal masses)
    sim = make_sim(few_particles_scene())
    s = sim.stepper
    d = np.asarray(direction)
    norm = np.linalg.norm(d)
    d = np.array([1.0, 0.0, 0.0]) if norm < 1e-3 else d / norm
    r = frac * sim.h
    s.n = 2
    s.pos[:, 0] = 0.5
    s.pos[:, 1] = 0.5 + r * d
    s.vel[:, :2] = np.reshape(velocities, (3, 2))
    s.ids[:2] = [0, 1]
    forces_now(sim)
    a = s.acc[:, :2]
    assert np.all(np.isfinite(a)) and s.prs[0] > 0
    # the same terms with opposite signs: equal to a few ulp of their size
    np.testing.assert_allclose(a[:, 0], -a[:, 1], rtol=0, atol=1e-13 * np.abs(a).max() + 1e-300)
    # pressure pushes apart along the line of centres; viscosity drags along v_ij
    if r > 1e-6 * sim.h:
        rho, p, acc, _ = brute_force(sim)
        np.testing.assert_allclose(a.T, acc, rtol=1e-11, atol=1e-11 * np.abs(acc).max() + 1e-300)


def test_coincident_particles_push_apart_along_x_without_nan():
    sim = make_sim(few_particles_scene())
    s = sim.stepper
    s.n = 3
    s.pos[:, :3] = 0.5  # three particles on one point: positive pressure
    s.vel[:, :3] = 0.0
    s.ids[:3] = [0, 1, 2]
    forces_now(sim)
    a = s.acc[:, :3]
    assert np.all(np.isfinite(a))
    assert np.all(a[1:] == 0.0)  # along x only
    assert np.abs(a[0]).max() > 0
    assert abs(a[0].sum()) <= 1e-12 * np.abs(a[0]).max()  # momentum still conserved


def test_an_isolated_particle_feels_nothing():
    sim = make_sim(few_particles_scene())
    s = sim.stepper
    s.n = 1
    s.pos[:, 0] = 0.5
    forces_now(sim)
    assert s.prs[0] > 0 and np.all(s.acc[:, 0] == 0.0)  # pressure, but no neighbour to push
    w0 = float(kernel_w(sim.scene["kernel.density"], 3, sim.h, 0.0))  # its own W(0)
    assert s.rho[0] == pytest.approx(sim.scene["fluid.mass"] * w0, rel=1e-14)


# -- half pairs: each pair computed once, over many chunks of several colours -------------------

def test_half_pairs_over_many_chunks_equal_brute_force_and_do_not_depend_on_threads():
    import numba

    from sphsim.solver import chunks as chunking

    t = floating_scene(3, viscosity={"model": "morris", "nu": 0.02}, n_side=12)
    sim = make_sim(t)
    amax2, _ = forces_now(sim)
    s, n = sim.stepper, sim.n
    size, chunks = int(s.lists.chunks[0]), int(s.lists.chunks[1])
    # enough chunks that every colour runs several, and pairs cross chunk borders
    assert chunks >= 2 * chunking.NCOLOUR and size < n
    rho, p, acc, scale = brute_force(sim)
    np.testing.assert_allclose(s.rho[:n], rho, rtol=TOL["float64"])
    got = s.acc[:, :n].T.astype(np.float64)
    assert np.all(np.abs(got - acc).max(axis=1) <= TOL["float64"] * 10 * scale)
    assert amax2 == pytest.approx(np.max(np.sum(got**2, axis=1)), rel=1e-12)
    one = (s.rho[:n].copy(), s.acc[:, :n].copy())
    threads = numba.get_num_threads()
    numba.set_num_threads(2)
    try:
        sim2 = make_sim(t)
        forces_now(sim2)
    finally:
        numba.set_num_threads(threads)
    s2 = sim2.stepper
    assert np.array_equal(s2.rho[:n], one[0]) and np.array_equal(s2.acc[:, :n], one[1])


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 20000), st.integers(0, 30000))
def test_chunk_plan_keeps_the_chunks_of_a_colour_apart(n, reach):
    from sphsim.solver import chunks as chunking

    plan = np.zeros(2, np.int64)
    chunking.chunk_plan(n, reach, plan)
    size, chunks, nc = int(plan[0]), int(plan[1]), chunking.NCOLOUR
    assert size >= 1 and chunks * size >= n and (chunks - 1) * size < max(n, 1)
    # a pair's upper particle is at most `reach` past the lower: chunk c writes to
    # chunks c .. c + nc - 1 only, so chunks of one colour (nc apart) never share one
    assert (nc - 1) * size >= reach
    # every chunk runs once, in the pass of its colour; the last colour's tasks finish
    # every particle once, after all the chunks that add to it have run
    ran = {}
    finished = []
    for colour in range(nc):
        last = colour == nc - 1
        for t in range(chunking.chunk_tasks.py_func(chunks, colour, nc)):
            c = chunking.task_chunk.py_func(t, colour, nc)
            if 0 <= c < chunks:
                assert c % nc == colour and c not in ran
                ran[c] = colour
            if last:
                a, b = chunking.finished_range.py_func(t, nc, size, chunks, n)
                for i in range(a, b):
                    writers = range(max(i // size - nc + 1, 0), i // size + 1)
                    assert all(w in ran for w in writers), (i, list(writers))
                finished.extend(range(a, b))
    assert sorted(ran) == list(range(chunks))
    assert finished == list(range(n))
