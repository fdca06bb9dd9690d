"""Compiling a cold start over several processes (sphsim/solver/precompile.py)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import ROOT, small_scene, toml_text
from sphsim.solver import precompile
from sphsim.errors import InputError
from sphsim.jit import KERNEL_MODULES
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation

PRODUCTION = ["cells", "reorder", "search", "density", "update", "forces"]
PHASED = ["cells", "reorder", "search", "density", "pressure", "pair_forces", "gravity", "update",
          "walls", "watch"]


@pytest.mark.parametrize("names", [PRODUCTION, PHASED])
@pytest.mark.parametrize("k", [1, 2, 3, 4, 8])
def test_share_gives_every_part_once_in_balanced_shares(names, k):
    shares = precompile.share(names, k)
    flat = [u for s in shares for u in s]
    assert sorted(flat) == sorted(names)  # each part once
    assert 1 <= len(shares) <= min(k, len(names))
    if k == 1:
        assert shares == [names]
        return
    cost = precompile.COST
    loads = [sum(cost[u] for u in s) + (precompile.HELPER_START if i else 0.0)
             for i, s in enumerate(shares)]
    # largest first, each to the least loaded share: no share exceeds another by more
    # than its own last (smallest) part
    for i, s in enumerate(shares):
        last = min(cost[u] for u in s)
        assert loads[i] - last <= min(loads) + 1e-9
    assert max(names, key=cost.get) in shares[0]  # this process starts first


def test_the_marker_follows_the_sources_place_and_times(tmp_path, monkeypatch):
    # numba keys its cache entries by the source files' paths and modification times, so a
    # marker must not say "cached" for a copy of the same sources elsewhere, or reinstalled
    st = SimpleNamespace(ch=(3, 1, 0), dtype=np.dtype(np.float32), phased=False,
                         scheme=SimpleNamespace(name="wcsph"))
    here = precompile.marker(st)
    assert here is not None and here == precompile.marker(st)
    copy = tmp_path / "sphsim"
    for name in KERNEL_MODULES:  # (copy2 keeps the modification times)
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(precompile.package_folder() / name, copy / name)
    monkeypatch.setattr(precompile, "__file__", str(copy / "solver" / "precompile.py"))
    there = precompile.marker(st)
    assert there != here and there.parent == here.parent
    t = (copy / "solver" / "grid.py").stat().st_mtime_ns
    os.utime(copy / "solver" / "grid.py", ns=(t, t + 10**9))
    assert precompile.marker(st) != there


def test_workers_reads_the_environment(monkeypatch):
    monkeypatch.setenv("SPHSIM_COMPILE_WORKERS", "3")
    assert precompile.workers() == 3
    monkeypatch.setenv("SPHSIM_COMPILE_WORKERS", " 1 ")
    assert precompile.workers() == 1
    monkeypatch.delenv("SPHSIM_COMPILE_WORKERS")
    assert 1 <= precompile.workers() <= precompile.WORKERS
    for bad in ("0", "-2", "two", "1.5"):
        monkeypatch.setenv("SPHSIM_COMPILE_WORKERS", bad)
        with pytest.raises(InputError, match="SPHSIM_COMPILE_WORKERS"):
            precompile.workers()


def test_bad_workers_value_is_one_message_before_anything_is_written(cli, in_tmp, monkeypatch):
    monkeypatch.setenv("SPHSIM_COMPILE_WORKERS", "many")
    (in_tmp / "s.toml").write_text(toml_text(small_scene(2)))
    r = cli("run", "s.toml", "--out", "o.h5", "--max-steps", "2", "-q")
    assert r.exit_code == 2
    assert "SPHSIM_COMPILE_WORKERS='many'" in r.output and "Traceback" not in r.output
    assert not (in_tmp / "o.h5").exists()


def _sim():
    return Simulation(parse_scene(toml_text(small_scene(2)), "<small>"))


def _steps(sim, k):
    for _ in range(k):
        sim.advance()
    return sim.stepper.pos[:, :sim.n].copy(), sim.stepper.vel[:, :sim.n].copy()


@pytest.mark.parametrize("how", ["fails", "missing"])
def test_a_helper_that_fails_costs_only_time(how, tmp_path, monkeypatch):
    # the helper exits with an error (or cannot start): the report says so, the marker is
    # not written (the next start tries again), and the run goes on with this process
    # compiling what is missing, to the same results as a run that never started one
    ref = _steps(_sim(), 5)
    mark = tmp_path / "marker"
    monkeypatch.setattr(precompile, "marker", lambda st: mark)
    monkeypatch.setenv("SPHSIM_COMPILE_WORKERS", "2")
    if how == "fails":
        exe = tmp_path / "python"
        exe.write_text("#!/bin/sh\necho 'first line' >&2\necho 'helper broke' >&2\nexit 3\n")
        exe.chmod(0o755)
    else:
        exe = tmp_path / "no-such-python"
    monkeypatch.setattr(sys, "executable", str(exe))
    sim = _sim()
    got = _steps(sim, 5)
    rep = sim.stepper.compile_report
    if how == "fails":
        assert rep["processes"] == 2
        assert rep["failed"] == rep["shares"][1] and rep["errors"] == ["helper broke"]
    else:
        assert rep["processes"] == 1 and len(rep["shares"]) == 2
    assert not mark.exists()
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)


_CHILD = r"""
import json, sys
import numpy as np
from sphsim.scene.loader import parse_scene
from sphsim.solver.simulation import Simulation
sim = Simulation(parse_scene(sys.stdin.read(), "<small>"))
st = sim.stepper
st.prepare()
after = {k: sum(p.stats.cache_misses.values()) for k, p in st.passes.items()}
for _ in range(5):
    sim.advance()
np.save(sys.argv[1], np.concatenate([st.pos[:, :sim.n], st.vel[:, :sim.n]]))
print(json.dumps(dict(report=st.compile_report, misses_prepare=after,
    misses=({k: sum(p.stats.cache_misses.values()) for k, p in st.passes.items()}),
    hits={k: sum(p.stats.cache_hits.values()) for k, p in st.passes.items()})))
"""


@pytest.mark.slow
def test_cold_start_compiles_in_two_processes_and_runs_the_same(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(SPHSIM_CACHE_DIR=str(tmp_path / "cache"), SPHSIM_COMPILE_WORKERS="2",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p))
    text = toml_text(small_scene(2))
    # run from a folder holding another `sphsim` (as a source checkout does next to an
    # installed package): the helper must still import the parent's, whose cache entries
    # the parent reads (numba keys them by the source files' paths)
    work = tmp_path / "work"
    (work / "sphsim").mkdir(parents=True)
    (work / "sphsim" / "__init__.py").write_text("raise ImportError('the decoy sphsim')\n")
    child = tmp_path / "bin" / "child.py"
    child.parent.mkdir()
    child.write_text(_CHILD)
    runs = []
    for k in range(2):
        proc = subprocess.run([sys.executable, str(child), str(tmp_path / f"s{k}.npy")],
                              input=text, capture_output=True, text=True, timeout=600, env=env,
                              cwd=work)
        assert proc.returncode == 0, proc.stderr
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    cold, warm = runs
    rep = cold["report"]
    assert rep["processes"] == 2 and len(rep["shares"]) == 2
    assert rep["failed"] == [], rep["errors"]
    assert list((tmp_path / "cache").rglob("sphsim-compiled/*"))  # the marker
    here, helper = rep["shares"]
    for name in cold["misses"]:
        if name in helper:  # compiled by the helper, loaded from the cache here
            assert cold["misses"][name] == 0 and cold["hits"][name] >= 1, name
        elif name in here:
            assert cold["misses_prepare"][name] >= 1, name
        # the steps compiled nothing more
        assert cold["misses"][name] == cold["misses_prepare"][name], name
    # warm: the marker is there, so no helper starts, and everything loads from the cache
    assert warm["report"]["processes"] == 1 and warm["report"]["shares"] == []
    assert sum(warm["misses"].values()) == 0 and all(v >= 1 for v in warm["hits"].values())
    # the same results as this process's passes (compiled here or loaded, another cache)
    pos, vel = _steps(_sim(), 5)
    want = np.concatenate([pos, vel])
    for k in range(2):
        np.testing.assert_array_equal(np.load(tmp_path / f"s{k}.npy"), want)
