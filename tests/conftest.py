"""Shared test helpers.

- `in_tmp`: a fresh temporary folder that is also the working folder.
- `toml_text(tables)`: a scene dict -> TOML text ([[block]] etc. from lists of dicts).
- `small_scene(dim)`: the tables of a small, fast scene (2D: 100 particles, 3D: 216);
  its compile-time choices equal those of configs/tank2d.toml / tank3d.toml, so the
  tests share compiled passes with the shipped-scene tests.
- `write_scene(path, tables)`: write a scene file, returns its path.
- `cli`: run `sphsim ...` in-process (click CliRunner); restores the numba thread count.

Compile time dominates the suite: every distinct set of scene choices (dimension,
kernels, EOS, viscosity, walls, periodic axes, obstacles, precision) compiles new
passes. Reuse `small_scene` (or the shipped configs) where the choices do not matter.
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"

_SMALL = {
    2: {
        "scene": {"name": "small 2D", "dim": 2},
        "domain": {"lo": [0.0, 0.0], "hi": [0.4, 0.3]},
        "fluid": {"rest_density": 1000.0, "spacing": 0.02, "h_ratio": 2.5},
        "eos": {"model": "tait", "sound_speed": 20.0, "clamp_negative": True},
        "viscosity": {"model": "morris", "nu": 1e-3},
        "time": {"duration": 0.02, "dt": 0.0},
        "output": {"path": "small.h5", "interval": 0.005},
        "block": [{"lo": [0.0, 0.0], "hi": [0.2, 0.2]}],
    },
    3: {
        "scene": {"name": "small 3D", "dim": 3},
        "domain": {"lo": [0.0, 0.0, 0.0], "hi": [0.3, 0.3, 0.3]},
        "fluid": {"rest_density": 1000.0, "spacing": 0.025, "h_ratio": 2.0},
        "eos": {"model": "tait", "sound_speed": 20.0, "clamp_negative": True},
        "viscosity": {"model": "morris", "nu": 1e-3},
        "time": {"duration": 0.01, "dt": 0.0},
        "output": {"path": "small3d.h5", "interval": 0.0025},
        "block": [{"lo": [0.0, 0.0, 0.0], "hi": [0.15, 0.15, 0.15]}],
    },
}


def small_scene(dim: int = 2) -> dict:
    """A deep copy of the small scene's tables (edit freely)."""
    return copy.deepcopy(_SMALL[dim])


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def toml_text(tables: dict) -> str:
    """TOML text of {table: {key: value}} (a list of dicts is an array of tables)."""
    out = []
    for name, body in tables.items():
        if isinstance(body, list):
            for item in body:
                out.append(f"[[{name}]]")
                out += [f"{k} = {_value(v)}" for k, v in item.items()]
                out.append("")
        else:
            out.append(f"[{name}]")
            out += [f"{k} = {_value(v)}" for k, v in body.items()]
            out.append("")
    return "\n".join(out)


def write_scene(path, tables) -> Path:
    """Write tables (a dict, or TOML text) to path."""
    p = Path(path)
    p.write_text(tables if isinstance(tables, str) else toml_text(tables), encoding="utf-8")
    return p


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    """A fresh temporary folder, made the working folder for the test."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture
def cli():
    """cli(*args) runs `sphsim args...` in-process and returns the click Result
    (.exit_code, .stdout, .stderr, .output, .exception)."""
    import numba
    from click.testing import CliRunner

    from sphsim.cli import cli as group

    threads = numba.get_num_threads()
    runner = CliRunner()

    def invoke(*args):
        try:
            return runner.invoke(group, [str(a) for a in args], catch_exceptions=True)
        finally:
            numba.set_num_threads(threads)  # --threads must not leak into other tests

    return invoke


def sphsim_command() -> list[str]:
    """argv prefix that runs the sphsim command line in a fresh process."""
    return [sys.executable, "-m", "sphsim"]
