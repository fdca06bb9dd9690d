"""The vectorised candidate test of the neighbour search (simd.py) against numpy, and
the search with it against the search without it; the vector force block against the
scalar force loop."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from conftest import toml_text
from sphsim.solver import density, search, simd
from sphsim.solver import layout as L
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation

needs_avx512 = pytest.mark.skipif(not simd.AVAILABLE, reason="the CPU has no AVX-512")


@njit
def scan_run(pos, s, e, p, hc2, tag, out, dim):
    """The search's use of it: blocks of 16 from s while they fit, packed one after another."""
    k = 0
    j = np.uint64(s)
    while j < np.uint64(e):
        if dim == 3:
            k += simd.scan16_3d(pos, j, np.uint64(e), p[0], p[1], p[2], hc2, out, np.uint64(k),
                                tag)
        else:
            k += simd.scan16_2d(pos, j, np.uint64(e), p[0], p[1], p[1], hc2, out, np.uint64(k),
                                tag)
        j += np.uint64(16)
    return k


@needs_avx512
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("dim", [2, 3])
def test_the_packed_candidates_are_those_within_the_cutoff_in_order(dim, dtype):
    rng = np.random.default_rng(dim)
    n = 300
    pos = rng.uniform(0.0, 1.0, (dim, n)).astype(dtype)
    p = rng.uniform(0.0, 1.0, dim).astype(dtype)
    hc2 = dtype(0.35 ** 2)
    tag = 5 << L.JBITS
    for s, e in [(0, n), (7, 8), (3, 19), (16, 48), (40, 40), (250, 300), (1, 296)]:
        out = np.full(n + 16, -1, np.int32)
        k = scan_run(pos, s, e, p, hc2, tag, out, dim)
        r2 = ((p[:, None].astype(float) - pos[:, s:e].astype(float)) ** 2).sum(0)
        # (no candidate this near the cutoff, where the order of the sums could decide)
        assert not np.any(np.abs(r2 / float(hc2) - 1) < 1e-4)
        want = np.arange(s, e)[r2 < hc2]
        assert k == want.size, (s, e)
        assert np.array_equal(out[:k], (want | tag).astype(np.int32)), (s, e)


@needs_avx512
def test_the_search_lists_the_same_entries_with_and_without_it(monkeypatch):
    # a dam break in motion, mirror walls: every row equal, entry for entry
    tables = {"scene": {"dim": 3},
              "domain": {"lo": [0, 0, 0], "hi": [2.4, 1.6, 0.8], "walls": "mirror"},
              "fluid": {"spacing": 0.05, "h": 0.1}, "time": {"duration": 1.0},
              "block": [{"lo": [0, 0, 0], "hi": [0.8, 0.6, 0.8], "hydrostatic": False}]}  # it falls
    sim = Simulation(parse_scene(toml_text(tables), "simd-test.toml"))
    sim.run(max_steps=120)
    s = sim.stepper
    s.sort_cells()
    s.reorder()
    rows = {}
    for vec in (True, False):
        monkeypatch.setattr(simd, "AVAILABLE", vec)
        run = search.build_search_pass(s.ch)
        size = search.region_chunk(s.n)
        reg = np.zeros(-(-s.n // size) + 1, np.int64)
        need = np.full(s.capacity, 64, np.int32)
        search.plan_regions(need, s.n, size, 64, reg)
        ls = s.lists._replace(entries=np.zeros(int(reg[-1]) + 1, np.int32))
        over, reach = run(s.pos, s.n, s.cells, s.prm, ls, need, reg, size)
        assert over == 0
        rows[vec] = ([ls.entries[ls.start[i]: ls.start[i] + ls.length[i]].copy() for i in range(s.n)],
                     ls.real[:s.n].copy())
    assert all(np.array_equal(a, b) for a, b in zip(rows[True][0], rows[False][0]))
    assert np.array_equal(rows[True][1], rows[False][1])
    assert sum(r.size for r in rows[True][0]) > 10 * s.n  # the rows are not trivially empty
    assert any((r >> L.JBITS).any() for r in rows[True][0])  # with ghost entries


def test_without_avx512_the_code_holds_no_x86_only_instruction(monkeypatch):
    # on another CPU the search never calls it, but compiles it: the code must not name
    # the AVX-512 compress (LLVM could not select it there)
    monkeypatch.setattr(simd, "AVAILABLE", False)

    @njit
    def call(pos, out):
        return simd.scan16_3d(pos, np.uint64(0), np.uint64(4), pos[0, 0], pos[1, 0], pos[2, 0],
                              1.0, out, np.uint64(0), 0)

    pos = np.zeros((3, 4))
    out = np.zeros(20, np.int32)
    assert call(pos, out) == 0
    ir = "".join(call.inspect_llvm().values())
    assert "llvm.x86.avx512" not in ir and "mask.compress" not in ir


# (no slip only with viscosity: it changes only the ghosts' velocities, which only the
# viscosity reads; each new set of choices compiles a whole stepper)
@pytest.mark.parametrize("precision,viscosity,slip", [
    ("float32", "mueller", "free"), ("float64", "mueller", "free"), ("float32", "none", "free"),
    ("float64", "none", "free"), ("float32", "mueller", "no")])
def test_the_vector_force_block_gives_the_scalar_loops_accelerations(precision, viscosity, slip):
    # a dam break in motion with mirror walls (ghost segments beside the real ones, both in
    # blocks of eight too), rows of every length: the production force pass against the
    # same pass without the blocks
    from sphsim.solver import forces

    tables = {"scene": {"dim": 3, "precision": precision},
              "domain": {"lo": [0, 0, 0], "hi": [2.4, 1.6, 0.8], "walls": "mirror",
                         "slip": slip},
              "fluid": {"spacing": 0.05, "h": 0.1}, "time": {"duration": 1.0},
              # strong enough that the ghosts' mirrored velocities show in the sums
              "viscosity": {"model": viscosity, **({"epsilon": 20.0} if viscosity == "mueller" else {})},
              "block": [{"lo": [0, 0, 0], "hi": [0.8, 0.6, 0.8], "hydrostatic": False}]}  # it falls
    sim = Simulation(parse_scene(toml_text(tables), "simd-force.toml"))
    sim.run(max_steps=60)
    s, n = sim.stepper, sim.n
    nn, ng = s.lists.near[:n], s.lists.near_ghosts[:n]
    assert np.any((nn % 8) != 0) and nn.max() > 16  # partial and whole blocks
    assert (ng > 0).sum() > n // 10 and ng.max() > 8  # ghost segments, some over a block
    got = []
    for vector in (True, False):
        fp = forces.build_force_pass(s.ch, True, True, False, gravity=True, vector=vector)
        amax, vmax = fp(s.particles, s.lists, n, s.prm, s.tmax)
        got.append((s.particles.acc[:n].astype(np.float64), float(amax), float(vmax)))
    (a, am, vm), (b, bm, bv) = got
    assert np.all(a[:, 3] == 0) and np.all(b[:, 3] == 0)  # the spare slot stays zero
    scale = np.abs(b).max()
    assert scale > 1.0  # the fluid is under pressure: the check has something to check
    # the block sums eight terms as a tree, the loop one by one: round-off apart
    eps = 1e-4 if precision == "float32" else 1e-12
    assert np.abs(a - b).max() <= eps * scale
    assert am == pytest.approx(bm, rel=10 * eps) and vm == bv


@pytest.mark.parametrize("precision,h", [("float32", 0.1), ("float64", 0.1), ("float32", 0.15)])
def test_the_vector_density_block_gives_the_scalar_loops_densities_and_rows(precision, h):
    # a dam break in motion with mirror walls, its lists kept from the last step while the
    # particles moved: the production list density against the same pass without the
    # blocks, from the same state. h = 0.15 (3 spacings) makes rows of more than
    # simd.D8_MAX_ROW real entries, which take more than one call of the block
    tables = {"scene": {"dim": 3, "precision": precision},
              "domain": {"lo": [0, 0, 0], "hi": [2.4, 1.6, 0.8], "walls": "mirror"},
              "fluid": {"spacing": 0.05, "h": h}, "time": {"duration": 1.0},
              "block": [{"lo": [0, 0, 0], "hi": [0.8, 0.6, 0.8], "hydrostatic": False}]}  # it falls
    sim = Simulation(parse_scene(toml_text(tables), "simd-density.toml"))
    sim.run(max_steps=40)
    s, n = sim.stepper, sim.n
    assert L.vector_density(s.ch) and not s.stale
    assert np.array_equal(s.particles.packed[:n, :3], s.pos[:, :n].T)  # the update pass keeps the copy
    nr, nl = s.lists.real[:n], s.lists.length[:n]
    assert np.any(nr % 8 != 0) and nr.max() > 16 and (nl - nr).max() > 8
    if h > 0.1:
        assert np.any(nr > simd.D8_MAX_ROW) and np.any(nr <= simd.D8_MAX_ROW)
    state = [a.copy() for a in (s.lists.entries, s.lists.near, s.lists.near_ghosts)]
    got = []
    for vector in (True, False):
        s.lists.entries[:], s.lists.near[:], s.lists.near_ghosts[:] = (a.copy() for a in state)
        dp = density.build_density_pass(s.ch, with_pressure=True, vector=vector)
        dp(s.particles, s.lists, n, s.prm)
        got.append((s.rho[:n].astype(np.float64), s.lists.near[:n].copy(), s.lists.near_ghosts[:n].copy(),
                    [s.lists.entries[s.lists.start[i]: s.lists.start[i] + s.lists.length[i]].copy() for i in range(n)],
                    s.particles.packed[:n].astype(np.float64)))
    (ra, nna, nga, rowa, pka), (rb, nnb, ngb, rowb, pkb) = got
    # the same entries within h, first and in the same order (what the force pass reads),
    # and the same rows: the entries beyond h may stand in another order (the scalar loop
    # also swaps those that were within h at the last density)
    assert np.array_equal(nna, nnb) and np.array_equal(nga, ngb)
    nr = s.lists.real[:n]
    for i in range(n):
        a, b = rowa[i], rowb[i]
        assert np.array_equal(a[:nna[i]], b[:nna[i]]), i
        assert np.array_equal(a[nr[i]:nr[i] + nga[i]], b[nr[i]:nr[i] + nga[i]]), i
        assert np.array_equal(np.sort(a[:nr[i]]), np.sort(b[:nr[i]])), i
        assert np.array_equal(np.sort(a[nr[i]:]), np.sort(b[nr[i]:])), i
    before = state[0]
    reordered = sum(not np.array_equal(before[s.lists.start[i]: s.lists.start[i] + s.lists.length[i]], rowa[i])
                    for i in range(n))
    assert reordered > 0  # entries crossed h since the last density: rows were reordered
    # the block sums eight terms as a tree, the loop one by one: round-off apart
    eps = 2e-6 if precision == "float32" else 1e-13
    assert np.abs(ra / rb - 1).max() <= eps
    assert np.abs(pka - pkb).max() <= 1e3 * eps * np.abs(pkb).max()
