"""Shared test helpers.

- `in_tmp`: a fresh temporary folder that is also the working folder.
- `toml_text(tables)`: a scene dict -> TOML text ([[block]] etc. from lists of dicts).
- `small_scene(dim)`: the tables of a small, fast scene (2D: 100 particles, 3D: 216);
  its compile-time choices equal those of configs/tank2d.toml / tank3d.toml, so the
  tests share compiled passes with the shipped-scene tests.
- `write_scene(path, tables)`: write a scene file, returns its path.
- `cli`: run `sphsim ...` in-process (click CliRunner); restores the numba thread count.
- `kernel_w(name, dim, h, r2)`, `kernel_g(name, dim, h, r)`: the density kernels W and the
  pressure-gradient magnitudes |grad W| written out in numpy from their formulas
  (sphsim/physics/kernels.py docstring), for brute-force checks.
- `read_frames(path)`: every complete frame of an output file, read with plain h5py.
- `one_thread`: numba on one thread for a module (results do not depend on the thread
  count, and on a busy 2-core machine each parallel region of a tiny test scene costs
  milliseconds of thread wake-up); use `pytestmark = pytest.mark.usefixtures("one_thread")`.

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


@pytest.fixture(scope="module")
def one_thread():
    import numba

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(threads)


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
            return runner.invoke(group, [str(a) for a in args], prog_name="sphsim", catch_exceptions=True)
        finally:
            numba.set_num_threads(threads)  # --threads must not leak into other tests

    return invoke


def _C(dim: int, c3: float, c2: float) -> float:
    return c3 if dim == 3 else c2


def kernel_w(name: str, dim: int, h: float, r2):
    """Density kernel W(r) for squared distances r2 (zero for r >= h), written out from the
    published formulas (not the package's), for brute-force checks."""
    import math

    import numpy as np

    pi = math.pi
    r2 = np.asarray(r2, float)
    inside = r2 < h * h
    q = np.sqrt(r2) / h
    poly6 = _C(dim, 315 / (64 * pi * h**9), 4 / (pi * h**8))
    if name == "poly6":
        w = poly6 * (h * h - r2) ** 3
    elif name == "paper16":  # the paper's eq. 10 as printed, with the poly6 constant
        w = poly6 * np.maximum(h**1.6 - r2**0.8, 0.0) ** 4
    elif name == "wendland":  # Wendland C2
        w = _C(dim, 21 / (2 * pi * h**3), 7 / (pi * h**2)) * (1 - q) ** 4 * (1 + 4 * q)
    elif name == "wendland_c4":  # Wendland C4 (Dehnen & Aly 2012, support h)
        w = _C(dim, 495 / (32 * pi * h**3), 9 / (pi * h**2)) * (1 - q) ** 6 * (
            1 + 6 * q + 35 / 3 * q * q)
    elif name == "cubic":  # the cubic B-spline (Monaghan 1992), support h
        f = np.where(q <= 0.5, 6 * (q**3 - q**2) + 1, 2 * (1 - q) ** 3)
        w = _C(dim, 8 / (pi * h**3), 40 / (7 * pi * h**2)) * f
    else:
        raise KeyError(f"no reference formula for density kernel {name!r}: add one here")
    return np.where(inside, w, 0.0)


def kernel_g(gradient: str, density: str, dim: int, h: float, r):
    """|grad W| (grad_i W_ij = -g r_ij / r) of kernel.gradient = `gradient` with
    kernel.density = `density`, at distances r (zero for r >= h), from the published
    formulas."""
    import math

    import numpy as np

    pi = math.pi
    r = np.asarray(r, float)
    q = r / h
    spiky = _C(dim, 45 / (pi * h**6), 30 / (pi * h**5))
    poly6 = _C(dim, 315 / (64 * pi * h**9), 4 / (pi * h**8))
    if gradient == "spiky":
        g = spiky * (h - r) ** 2
    elif gradient == "spiky_paper":  # the paper's eq. 15 as printed
        g = spiky * (h - r) ** 3
    elif gradient == "density":  # -dW/dr of the density kernel
        if density == "poly6":
            g = 6 * poly6 * r * (h * h - r * r) ** 2
        elif density == "paper16":
            g = 6.4 * poly6 * r**0.6 * np.maximum(h**1.6 - r**1.6, 0.0) ** 3
        elif density == "wendland":
            g = 20 * _C(dim, 21 / (2 * pi * h**3), 7 / (pi * h**2)) * q * (1 - q) ** 3 / h
        elif density == "wendland_c4":
            g = 56 / 3 * _C(dim, 495 / (32 * pi * h**3), 9 / (pi * h**2)) * q * (1 + 5 * q) * (
                1 - q) ** 5 / h
        elif density == "cubic":
            c = _C(dim, 8 / (pi * h**3), 40 / (7 * pi * h**2))
            g = c * np.where(q <= 0.5, 6 * q * (2 - 3 * q), 6 * (1 - q) ** 2) / h
        else:
            raise KeyError(f"no reference gradient for density kernel {density!r}: add one here")
    else:
        raise KeyError(f"no reference formula for kernel.gradient {gradient!r}: add one here")
    return np.where(r < h, g, 0.0)


def read_frames(path) -> list[dict]:
    """Every complete frame of a sphsim output file: dicts with "time", "step" and the
    stored particle fields (numpy arrays). Opened in SWMR mode, so a file being written
    (or left by a killed run) reads too."""
    import h5py

    with h5py.File(path, "r", swmr=True) as f:
        fr = f["frames"]
        n = min(fr[k].shape[0] for k in ("time", "step", "offset", "count"))
        out = []
        for k in range(n):
            a, c = int(fr["offset"][k]), int(fr["count"][k])
            d = {"time": float(fr["time"][k]), "step": int(fr["step"][k])}
            for name in f["particles"]:
                ds = f["particles"][name]
                if ds.shape[0] < a + c:  # rows not all written yet: not a complete frame
                    return out
                d[name] = ds[a:a + c]
            out.append(d)
        return out


def assert_same_frames(got: list[dict], want: list[dict]) -> None:
    """Bit-for-bit equality of frames (time, step and every field)."""
    import numpy as np

    assert len(got) == len(want), f"{len(got)} frames, expected {len(want)}"
    for k, (a, b) in enumerate(zip(got, want)):
        assert a.keys() == b.keys(), f"frame {k}: fields {sorted(a)} vs {sorted(b)}"
        for name in a:
            x, y = np.asarray(a[name]), np.asarray(b[name])
            same = x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
            assert same, f"frame {k}: {name} differs"


def status_of(path) -> dict:
    """The /status JSON of an output file."""
    import h5py

    with h5py.File(path, "r", swmr=True) as f:
        return json.loads(bytes(f["status"][()]).decode().strip())


def sphsim_command() -> list[str]:
    """argv prefix that runs the sphsim command line in a fresh process."""
    return [sys.executable, "-m", "sphsim"]


def straight_and_resumed(cli, tables: dict, folder, steps: int):
    """The scene `tables` run to its end (full.h5) and run for `steps` steps, then resumed
    to its end (part.h5), with `sphsim run`; returns the two paths."""
    scene = folder / "s.toml"
    scene.write_text(toml_text(tables))
    full, part = folder / "full.h5", folder / "part.h5"
    assert cli("run", scene, "--out", full, "-q").exit_code == 0
    assert cli("run", scene, "--out", part, "-q", "--max-steps", str(steps)).exit_code == 0
    res = cli("run", scene, "--resume", part, "-q")
    assert res.exit_code == 0, res.output
    return full, part
