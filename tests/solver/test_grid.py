"""Grid neighbour search and density against brute force (property-based).

Random particle sets, including points exactly on cell faces and on the domain
walls, coincident particles, periodic axes (minimum image) and mirror-wall
ghosts, are put straight into a Stepper; after its grid + density pass every
particle's neighbour list and density must equal an O(N^2) numpy computation.

Pairs whose squared distance lies within 1e-12 of h^2 may fall either way:
the jitted distance is computed with fastmath contraction (FMA), so it can
differ from numpy's in the last bits; such a pair adds at most C (1e-12 h^2)^3
to the density, far below any tolerance used here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import kernel_w, toml_text
from sphsim.solver import grid
from sphsim.solver import layout as L
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("one_thread")

BAND = 1e-12  # relative band around h^2 where a pair may fall either way (see above)
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def stepper_with(points, h, lo, hi, walls="reflect", periodic=None):
    """A Stepper holding exactly `points` (n, dim); the scene's block only sizes its capacity."""
    points = np.asarray(points, float)
    n, dim = points.shape
    lo, hi = list(map(float, lo)), list(map(float, hi))
    k = math.ceil(n ** (1 / dim)) + 1  # a k^dim lattice block in the low corner: capacity >= n
    spacing = min(h, min(b - a for a, b in zip(lo, hi)) / k) * (1 - 1e-6)
    block_hi = [a + k * spacing for a in lo]
    tables = {
        "scene": {"dim": dim},
        "domain": {"lo": lo, "hi": hi, "walls": walls, "periodic": periodic or [False] * dim},
        "fluid": {"rest_density": 1000.0, "spacing": spacing, "h": h},
        # the same equation of state and viscosity as the small scenes (shared compiled passes)
        "eos": {"model": "tait", "sound_speed": 20.0, "clamp_negative": True},
        "viscosity": {"model": "morris", "nu": 1e-3},
        "time": {"duration": 1.0},
        "block": [{"lo": lo, "hi": block_hi}],
    }
    sim = Simulation(parse_scene(toml_text(tables), "grid-test.toml"))
    s = sim.stepper
    assert n <= s.capacity <= 2 * (k + 1) ** dim
    s.n = n
    s.pos[:, :n] = points.T
    s.vel[:, :n] = 0.0
    s.ids[:n] = np.arange(n)
    return sim


def nearest_walls(x, h, lo, hi, periodic):
    """Per axis: the wall a particle at x mirrors across (the passes' rule: the nearer
    wall), or None when that wall is h or more away."""
    walls = []
    for a in range(len(x)):
        w = lo[a] if x[a] - lo[a] < hi[a] - x[a] else hi[a]
        walls.append(None if periodic[a] or abs(x[a] - w) >= h else w)
    return walls


def brute_force(pos, h, lo, hi, periodic, mirror, kernel):
    """For each i: {(j, S): r < h} (S = 0 real, else the mirrored axes), the same with
    the BAND widened both ways, and the kernel sum sum_j W (self included)."""
    n, dim = pos.shape
    h2 = h * h
    length = np.asarray(hi) - np.asarray(lo)
    sure, maybe, wsum = [], [], np.zeros(n)
    for i in range(n):
        images = [(0, pos)]
        if mirror:
            walls = nearest_walls(pos[i], h, lo, hi, periodic)
            mask = sum(1 << a for a in range(dim) if walls[a] is not None)
            for S in range(1, 1 << dim):
                if S & mask == S:
                    img = pos.copy()
                    for a in range(dim):
                        if S >> a & 1:
                            img[:, a] = 2 * walls[a] - pos[:, a]
                    images.append((S, img))
        si, mi = set(), set()
        for S, img in images:
            d = pos[i] - img
            for a in range(dim):
                if periodic[a] and not S >> a & 1:
                    d[:, a] -= length[a] * np.round(d[:, a] / length[a])
            r2 = np.sum(d * d, axis=1)
            si |= {(j, S) for j in np.flatnonzero(r2 < h2 * (1 - BAND))}
            mi |= {(j, S) for j in np.flatnonzero(r2 < h2 * (1 + BAND))}
            wsum[i] += np.sum(kernel_w(kernel, dim, h, r2))
        sure.append(si)
        maybe.append(mi)
    return sure, maybe, wsum


def check_against_brute_force(sim, points, mirror=False):
    s = sim.stepper
    n = len(points)
    sc = sim.scene
    h, lo, hi = sc["fluid.h"], sc["domain.lo"], sc["domain.hi"]
    periodic = sc["domain.periodic"]
    ids_before = s.ids[:n].copy()
    s.neighbour_pass()
    # the reordering is a permutation that carries every particle's data along
    ids = s.ids[:n]
    assert sorted(ids.tolist()) == sorted(ids_before.tolist())
    pos = s.pos[:, :n].T.copy()
    assert np.array_equal(pos, np.asarray(points, float)[ids])
    sure, maybe, wsum = brute_force(pos, h, lo, hi, periodic, mirror, sc["kernel.density"])
    m = sc["fluid.mass"]
    for i in range(n):
        entries = s.neighbours(i).astype(np.int64)
        got = [(int(e & L.JMASK), int(e >> L.JBITS)) for e in entries]
        assert len(got) == len(set(got)), f"particle {i}: duplicate neighbour entries {got}"
        # the row's layout (layout.py): real particles (with half pairs those after i;
        # with periodic axes every one but i), then ghosts
        row = s.row(i).astype(np.int64)
        assert s.lists.near[i] <= s.lists.real[i] <= s.lists.length[i]
        assert all(row[: s.lists.real[i]] >> L.JBITS == 0) and all(row[s.lists.real[i]:] >> L.JBITS != 0)
        if any(periodic):
            assert i not in row[: s.lists.real[i]]
        else:
            assert all(row[: s.lists.real[i]] > i)
        found = set(got) - {(i, 0)}  # a particle may list itself (the force pass skips it)
        assert sure[i] - {(i, 0)} <= found <= maybe[i], (
            f"particle {i} at {pos[i]}: missing {sorted(sure[i] - {(i, 0)} - found)}, "
            f"extra {sorted(found - maybe[i])}")
        # float64 sums of <= a few hundred positive terms, grouped differently: 1e-12
        assert s.rho[i] == pytest.approx(m * wsum[i], rel=1e-12), f"density of particle {i}"
    if not mirror:
        assert all(e >> L.JBITS == 0 for i in range(n) for e in s.row(i))
    # the rows lie inside the list (its last entry is the search's spare) and apart
    spans = sorted((int(s.lists.start[i]), int(s.lists.start[i]) + int(s.lists.length[i])) for i in range(n))
    assert all(a >= 0 and b <= s.lists.entries.size - 1 for a, b in spans)
    assert all(b0 <= a1 for (_, b0), (a1, _) in zip(spans, spans[1:]))


@st.composite
def point_sets(draw, dim, lattice_domain=False, periodic=False):
    """(points (n, dim), h, lo, hi): uniform points, points on multiples of h/2
    (cell faces), on the walls, and duplicates."""
    h = draw(st.sampled_from([0.05, 0.125, 0.25, 0.3]))
    lo = [draw(st.sampled_from([0.0, -0.75, 1.25])) for _ in range(dim)]
    if lattice_domain:  # a length that is a multiple of h/2: grid cells sit on the lattice
        length = [draw(st.integers(6, 14)) * h / 2 for _ in range(dim)]
    else:
        length = [draw(st.floats(3.0 * h, 1.2)) for _ in range(dim)]
    hi = [a + b for a, b in zip(lo, length)]
    for a in range(dim):  # the rounding of lo + length must not undercut 3 h (a periodic minimum)
        while hi[a] - lo[a] < 3.0 * h:
            hi[a] = float(np.nextafter(hi[a], np.inf))
    n = draw(st.integers(1, 90))

    def coord(a):
        half = h / 2
        top = int(length[a] / half)
        return st.one_of(
            st.floats(lo[a], hi[a]),
            st.sampled_from([lo[a], hi[a]]),
            st.integers(0, top).map(lambda k: min(lo[a] + k * half, hi[a])),
        )

    pts = [[draw(coord(a)) for a in range(dim)] for _ in range(n)]
    dup = draw(st.integers(0, 10))
    for _ in range(dup):
        pts.append(list(pts[draw(st.integers(0, len(pts) - 1))]))
    return np.array(pts, float), h, lo, hi


# -- plain walls (no ghosts) -------------------------------------------------------------------


@settings(max_examples=60, **SETTINGS)
@given(point_sets(2) | point_sets(2, lattice_domain=True))
def test_neighbours_2d_equal_brute_force(case):
    pts, h, lo, hi = case
    check_against_brute_force(stepper_with(pts, h, lo, hi), pts)


@settings(max_examples=60, **SETTINGS)
@given(point_sets(3) | point_sets(3, lattice_domain=True))
def test_neighbours_3d_equal_brute_force(case):
    pts, h, lo, hi = case
    check_against_brute_force(stepper_with(pts, h, lo, hi), pts)


def test_all_particles_on_one_point():
    pts = np.full((40, 3), 0.5)
    sim = stepper_with(pts, 0.2, [0, 0, 0], [1, 1, 1])
    check_against_brute_force(sim, pts)
    s = sim.stepper
    assert np.all(s.rho[:40] == s.rho[0])


def test_particles_in_the_domain_corners():
    pts = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)]
                   + [[0.0, 0.0, 0.1], [1.0, 0.9, 1.0]])
    check_against_brute_force(stepper_with(pts, 0.3, [0, 0, 0], [1, 1, 1]), pts)


def test_a_sparse_spread_over_a_large_box_coarsens_the_grid():
    # h = 0.01 in a 10 m box: a grid of h-cells would need 1e12 cells; memory must
    # follow the particle count, and the neighbours must still be exact
    rng = np.random.default_rng(7)
    centres = rng.uniform(0.5, 9.5, (6, 3))
    pts = np.concatenate([c + rng.uniform(-0.01, 0.01, (15, 3)) for c in centres] + [[[0, 0, 0], [10, 10, 10]]])
    sim = stepper_with(pts, 0.01, [0, 0, 0], [10, 10, 10])
    check_against_brute_force(sim, pts)
    assert sim.stepper.cells.shape[3] <= sim.stepper.max_cells


@pytest.mark.parametrize("guess", [0, 1, 2, 3, 5, 8])
def test_rows_planned_too_small_are_planned_anew_and_stay_exact(guess):
    # a dense cluster outgrows a first guess of its rows: the search must plan the
    # regions anew from the counts it found, redo, and give the exact lists
    rng = np.random.default_rng(guess)
    pts = np.concatenate([rng.uniform(0.4, 0.6, (30, 3)), rng.uniform(0.0, 1.0, (30, 3))])
    sim = stepper_with(pts, 0.2, [0, 0, 0], [1, 1, 1])
    s = sim.stepper
    s.need[:] = guess
    s.region_pad = 0
    check_against_brute_force(sim, pts)
    # the one region (60 rows) had room for 60 guess + 60 guess // 8 + 1 entries: the
    # search was redone exactly when some row did not fit there
    room = 60 * guess + 60 * guess // 8 + 1
    nl, need = s.lists.length[:60].astype(int), s.need[:60].astype(int)
    assert s.replans == int(np.max(np.cumsum(nl) - nl + need) >= room)
    assert guess > 2 or s.replans == 1


def search_in_one_region(s, room):
    """Run the search over the (already sorted) particles with one chunk of `room`
    entries. Returns (chunks that overflowed, [row per particle], need)."""
    n = s.n
    nbr = np.full(room + 1, -1, np.int32)
    reg = np.array([0, room], np.int64)
    need = np.zeros(s.capacity, np.int32)
    ls = s.lists._replace(entries=nbr)
    over, _ = s.passes["search"](s.pos, n, s.cells, s.prm, ls, need, reg, max(n, 1))
    rows = [nbr[ls.start[i]: ls.start[i] + ls.length[i]].tolist() for i in range(n)]
    return int(over), rows, need[:n].copy()


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("count", [1, 2, 5, 13])
def test_a_region_filled_exactly_holds_only_neighbours(count, periodic):
    # particle 0 has `count` neighbours, then more candidates outside h in the same cells;
    # a region with room for every row passes them unchanged, however tight, and one
    # entry less overflows (a row that fills the room had its last entry overwritten by
    # later candidates), with every row's count still exact
    pts = [[0.5, 0.5, 0.5]] + [[0.5 + 0.01 * k, 0.5, 0.5] for k in range(1, count)]
    pts += [[0.5 + 0.15 * math.cos(t), 0.5 + 0.15 * math.sin(t), 0.5] for t in np.linspace(0, 6, 12)]
    pts = np.array(pts)
    sim = stepper_with(pts, 0.1, [0, 0, 0], [1, 1, 1], walls="mirror" if periodic else "reflect",
                       periodic=[periodic] * 3)
    s = sim.stepper
    s.sort_cells()
    s.reorder()
    over, ref, need = search_in_one_region(s, 4096)
    assert over == 0
    # with periodic axes a row counts i itself, which the search takes out of it
    assert np.array_equal(need, [len(r) + (1 if periodic else 0) for r in ref])
    starts = np.cumsum([0] + [len(r) for r in ref])[:-1]
    tight = int(max(starts + need))  # the room every row needs: one more than it fills
    for room in range(max(tight - 3, 1), tight + 3):
        over, rows, got = search_in_one_region(s, room)
        assert np.array_equal(got, need), f"room {room}: counts"
        if room > tight:
            assert over == 0 and rows == ref, f"room {room}"
        else:
            assert over == 1, f"room {room}: the overflow went unseen"


def test_a_box_far_thinner_than_a_cell_keeps_its_pairs():
    # found by hypothesis: two particles 1e-192 m apart along y made the cells along y
    # 1e-192 m wide, and the search's cell range (cutoff / cell width) overflowed int64,
    # so particle 0 lost its neighbour; the cells are now at least the cutoff wide
    for pts in ([[0.0, 0.0], [0.0, 9.29563441e-193]], [[0.5, 0.5, 0.5], [0.5, 0.5, 0.5 + 1e-30]]):
        pts = np.array(pts)
        sim = stepper_with(pts, 0.05, [0.0] * pts.shape[1], [1.0] * pts.shape[1])
        check_against_brute_force(sim, pts)
        assert sim.stepper.lists.near[0] == 1


# -- periodic axes: minimum image ----------------------------------------------------------------


@settings(max_examples=50, **SETTINGS)
@given(point_sets(3, periodic=True) | point_sets(3, lattice_domain=True, periodic=True))
def test_neighbours_fully_periodic_equal_minimum_image_brute_force(case):
    pts, h, lo, hi = case
    sim = stepper_with(pts, h, lo, hi, walls="mirror", periodic=[True, True, True])
    assert not sim.choices.mirror  # no walls at all
    check_against_brute_force(sim, pts)


def test_periodic_rows_that_overflow_by_the_particle_itself_are_regrown():
    # found by the test above: 47 particles at 5 places, so each row overfills its list;
    # the search drops i itself from its row afterwards, and that must not turn a row
    # one entry too long (its last entry overwritten by later candidates) into a fit
    at = {"a": [0.0, 0.0, 1.5], "b": [0.5, 0.0, 2.0], "c": [0.0, 0.0, 2.0], "d": [0.0, 0.5, 2.0]}
    order = "xbcabbcbaaaacbaabddbcbbaadddccccccaccccacycaaaa"
    pts = np.array([[-0.125, 0.0, 1.5] if k == "x" else [-0.375, 0.0, 1.5] if k == "y" else at[k]
                    for k in order])
    sim = stepper_with(pts, 0.25, [-0.75, 0.0, 1.25], [0.5, 1.0, 2.25], walls="mirror",
                       periodic=[True, True, True])
    s = sim.stepper
    s.need[:] = 1  # every row outgrows its first guess
    s.region_pad = 0
    check_against_brute_force(sim, pts)
    assert s.replans == 1


def test_periodic_neighbours_across_the_seam():
    # two particles 0.02 apart across the x seam (0.99 and 0.01) are neighbours
    pts = np.array([[0.99, 0.5, 0.5], [0.01, 0.5, 0.5], [0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    sim = stepper_with(pts, 0.3, [0, 0, 0], [1, 1, 1], walls="mirror", periodic=[True, True, True])
    check_against_brute_force(sim, pts)
    s = sim.stepper
    k = {int(i): k for k, i in enumerate(s.ids[:5])}
    seam = {int(e & L.JMASK) for e in s.neighbours(k[0])}
    assert k[1] in seam


# -- mirror walls: ghosts ------------------------------------------------------------------------


@settings(max_examples=50, **SETTINGS)
@given(point_sets(2) | point_sets(2, lattice_domain=True))
def test_mirror_ghosts_2d_equal_brute_force(case):
    pts, h, lo, hi = case
    check_against_brute_force(stepper_with(pts, h, lo, hi, walls="mirror"), pts, mirror=True)


@settings(max_examples=40, **SETTINGS)
@given(point_sets(3) | point_sets(3, lattice_domain=True))
def test_mirror_ghosts_3d_equal_brute_force(case):
    pts, h, lo, hi = case
    check_against_brute_force(stepper_with(pts, h, lo, hi, walls="mirror"), pts, mirror=True)


@settings(max_examples=40, **SETTINGS)
@given(point_sets(3) | point_sets(3, lattice_domain=True))
def test_mirror_ghosts_with_a_periodic_axis_equal_brute_force(case):
    # the configs/martin_moyce_3d.toml layout: walls on x and y, periodic along z
    pts, h, lo, hi = case
    sim = stepper_with(pts, h, lo, hi, walls="mirror", periodic=[False, False, True])
    check_against_brute_force(sim, pts, mirror=True)


def test_a_resting_lattice_has_rest_density_inside_and_full_density_at_a_mirror_wall():
    # fluid.mass defaults to the mass at which the resting lattice has exactly the rest
    # density; a mirror wall gives the particles next to it their full kernel support
    # (their missing neighbours are their mirror images), so a lattice filling the box
    # has rest density everywhere, walls and corners included
    tables = {
        "scene": {"dim": 2},
        "domain": {"hi": [0.4, 0.4]},
        "fluid": {"rest_density": 1000.0, "spacing": 0.02, "h_ratio": 2.5},
        "eos": {"model": "tait", "sound_speed": 20.0, "clamp_negative": True},
        "viscosity": {"model": "morris", "nu": 1e-3},
        "time": {"duration": 1.0},
        "block": [{"lo": [0.0, 0.0], "hi": [0.4, 0.4], "hydrostatic": False}],  # the lattice
    }
    sim = Simulation(parse_scene(toml_text(tables), "lattice.toml"))
    sim.stepper.neighbour_pass()
    rho = sim.field("density")
    # the lattice sum is the same float64 sum in another order: 1e-12
    np.testing.assert_allclose(rho, 1000.0, rtol=1e-12)
    # and with 'reflect' walls the wall particles lack that support
    tables["domain"]["walls"] = "reflect"
    sim = Simulation(parse_scene(toml_text(tables), "lattice.toml"))
    sim.stepper.neighbour_pass()
    rho = sim.field("density")
    # (a corner particle keeps little more than its quarter of the support: 535 kg/m^2 with
    # poly6, 635 with Wendland C2)
    assert rho.min() < 0.75 * 1000.0 and rho.max() == pytest.approx(1000.0, rel=1e-12)


# -- the binning primitives -----------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 20), min_size=1, max_size=200))
def test_counting_sort_is_a_stable_sort(cells):
    cell = np.array(cells, np.int32)
    n, ncell = len(cells), 21
    cstart = np.zeros(ncell + 1, np.int32)
    perm = np.zeros(n, np.int32)
    grid.counting_sort(cell, n, ncell, cstart, perm)
    assert np.array_equal(perm, np.argsort(cell, kind="stable"))
    counts = np.bincount(cell, minlength=ncell)
    assert np.array_equal(cstart, np.concatenate([[0], np.cumsum(counts)]))


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 300), st.integers(0, 2**31))
def test_bounding_box_is_the_exact_min_and_max(n, seed):
    rng = np.random.default_rng(seed)
    pos = np.zeros((3, n + 5))
    pos[:, :n] = rng.normal(size=(3, n))
    pos[:, n:] = 1e9  # beyond n: must be ignored
    part = np.zeros((grid.NCHUNK, 2, 3))
    out = np.zeros((2, 3))
    grid.bounding_box(pos, n, part, out)
    assert np.array_equal(out[0], pos[:, :n].min(axis=1))
    assert np.array_equal(out[1], pos[:, :n].max(axis=1))
