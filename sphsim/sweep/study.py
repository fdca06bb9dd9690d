"""A sweep file (TOML) -> the runs of a parameter study, every one validated before any starts.

    [study]
    scene = "tank2d"               # a scene file (relative to this file) or a built-in name
    set = ["time.duration=0.2"]    # overrides for every run, as `sphsim run --set`
    [axes]                         # each key is one axis; the axes multiply (Cartesian product)
    "fluid.spacing" = [0.02, 0.01]
    "time.cfl" = {start = 0.1, stop = 0.4, num = 4}
    [[zip]]                        # keys that change together: one axis
    "eos.sound_speed" = [20.0, 40.0]
    "time.dt_max" = [1e-3, 5e-4]
    [repeat]                       # every point `count` times, block.0.seed = 0, 1, ...
    count = 3
    key = "block.0.seed"

Every key and value is checked against the one parameter table (scene/params.py) with the
loader's own checks, then every run's whole scene is loaded, so a study that would fail at
run 900 is refused before run 1. A mistake is one SceneError naming the study file, the
table and the key. Nothing here imports Dask or compiles anything.

A run is named by its axis values and a content hash: the SHA-256 of every resolved
parameter of its scene (output.path left out: it does not change the run) and its repeat
index. The same parameters give the same file, so a second invocation finds it; a changed
value is a new run. The format: docs/sweep.md.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SceneError
from ..scene import loader
from ..scene.params import ARRAY_TABLES, BY_NAME, SINGLE_TABLES

TABLES = {
    "study": {"scene", "name", "folder", "set", "threads", "metrics"},
    "axes": None,  # parameter names
    "zip": None,  # [[zip]]: parameter names
    "repeat": {"count", "key", "seeds"},
    "probe": {"name", "field", "at", "time"},  # [[probe]]
}
METRICS = ("auto", "none", "tank", "martin_moyce")
PROBE_FIELDS = {"pressure": "Pa", "density": "kg/m^dim", "speed": "m/s", "velocity_x": "m/s",
                "velocity_y": "m/s", "velocity_z": "m/s"}
RANGE_KEYS = {"start", "stop", "num", "step", "log"}
MAX_RUNS = 100_000  # a typo such as num = 1e6 should not build a million scenes
NAME_CHARS = re.compile(r"[^A-Za-z0-9.,=+-]")


def builtin_scenes() -> dict[str, Path | None]:
    """Scene names a study may give instead of a path: the package's built-in dam break and
    the shipped configs/ (present in a source checkout)."""
    from ..accuracy.metrics import configs_dir

    out: dict[str, Path | None] = {"dambreak": None}  # None: the package's own copy
    d = configs_dir()
    if d.is_dir():
        for p in sorted(d.glob("*.toml")):
            out.setdefault(p.stem, p)
    return out


@dataclass
class Probe:
    name: str
    field: str
    at: list[float]
    time: float | None  # s; None: the last frame


@dataclass
class Run:
    index: int
    values: dict[str, Any]  # axis key -> value (what this run changes)
    repeat: int | None
    overrides: list[str]  # fixed, then axis `table.key=value` strings
    scene: Any  # the resolved Scene
    hash: str
    file: str  # file name in the study folder
    particles: int  # the most it holds (blocks and emitters' capacity)
    output_bytes: int  # before compression


@dataclass
class Study:
    path: Path | None  # the sweep file (None for a study given as a dict)
    name: str
    source: str  # for messages
    scene_source: str  # the base scene as loader messages name it
    scene_text: str
    folder: Path
    fixed: list[str]
    axes: list[tuple[list[str], list[tuple]]]  # (keys, values per point) per axis, in order
    repeat: dict | None
    threads: int | None  # Numba threads per run; None: as the cluster is sized
    metrics: str  # "tank", "martin_moyce" or "none" (resolved from "auto")
    probes: list[Probe] = field(default_factory=list)
    runs: list[Run] = field(default_factory=list)

    @property
    def axis_keys(self) -> list[str]:
        return [k for keys, _ in self.axes for k in keys]

    def describe_axes(self) -> str:
        parts = [" + ".join(keys) + f" x {len(vals)}" for keys, vals in self.axes]
        if self.repeat:
            parts.append(f"repeat x {self.repeat['count']}")
        return ", ".join(parts) or "no axes: one run"


# ---------------------------------------------------------------------------
# reading


def load_study(path_or_doc, folder: str | Path | None = None) -> Study:
    """Read and validate a study: a sweep file's path, or its tables as a dict (the Python
    API). folder overrides [study] folder. Raises SceneError (one line) on any mistake."""
    if isinstance(path_or_doc, dict):
        doc, path, source, base_dir = path_or_doc, None, "<study>", Path.cwd()
    else:
        path = Path(path_or_doc)
        source = str(path)
        if not path.is_file():
            raise SceneError(f"{path}: no such sweep file. Give the path of a .toml study "
                             "(its format: docs/sweep.md)")
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8-sig"))
        except (OSError, UnicodeDecodeError) as e:
            raise SceneError(f"{path}: cannot be read ({e}); give a readable UTF-8 TOML file") from None
        except tomllib.TOMLDecodeError as e:
            raise SceneError(f"{path}: TOML syntax error: {e}. Fix the syntax at that line") from None
        base_dir = path.resolve().parent
    return _build(doc, path, source, base_dir, folder)


def _fail(source: str, where: str, msg: str) -> SceneError:
    return SceneError(f"{source}: {where}: {msg}" if where else f"{source}: {msg}")


def _build(doc: dict, path: Path | None, source: str, base_dir: Path, folder) -> Study:
    for table, body in doc.items():
        if table not in TABLES:
            hint = difflib.get_close_matches(table, list(TABLES), n=1)
            raise _fail(source, f"[{table}]", "unknown table" + (
                f"; did you mean [{hint[0]}]?" if hint else
                "; a study has [study], [axes], [[zip]], [repeat] and [[probe]]"))
        want_list = table in ("zip", "probe")
        if want_list != isinstance(body, list):
            raise _fail(source, f"[{table}]", f"must be written [[{table}]] (it may repeat)"
                        if want_list else f"must be written [{table}] (it appears once)")
        for item in (body if want_list else [body]):
            if not isinstance(item, dict):
                raise _fail(source, f"[{table}]", "must be a table")
            allowed = TABLES[table]
            for k in item if allowed is not None else ():
                if k not in allowed:
                    raise _fail(source, f"[{table}] {k}", "unknown key; valid keys: " +
                                ", ".join(sorted(allowed)))
    st = doc.get("study", {})
    if "scene" not in st:
        raise _fail(source, "[study] scene", "missing; add `scene = \"path/to/scene.toml\"` or "
                    "a built-in name (" + ", ".join(builtin_scenes()) + ")")
    scene_source, scene_text, scene_name = _base_scene(st["scene"], base_dir, source)
    fixed = st.get("set", [])
    if not isinstance(fixed, list) or not all(isinstance(x, str) for x in fixed):
        raise _fail(source, "[study] set", 'expected a list of "table.key=value" strings, such '
                    'as ["time.duration=0.2"]')
    try:
        base = loader.parse_scene(scene_text, scene_source, fixed)
    except SceneError as e:
        raise SceneError(f"{source}: [study] scene {st['scene']!r}: {e}") from None
    name = st.get("name", path.stem if path else "study")
    if not isinstance(name, str) or not name.strip():
        raise _fail(source, "[study] name", "expected a non-empty string")
    f = folder if folder is not None else st.get("folder", path.stem if path else name)
    if not isinstance(f, (str, Path)) or not str(f).strip():
        raise _fail(source, "[study] folder", "expected a folder name (a string)")
    threads = st.get("threads")  # None: the cluster's choice (engine.plan)
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or
                                threads < 1):
        raise _fail(source, "[study] threads", f"expected a whole number of Numba threads per "
                    f"run, at least 1; got {threads!r}")
    metrics = st.get("metrics", "auto")
    if metrics not in METRICS:
        raise _fail(source, "[study] metrics", f"{metrics!r} is not allowed; choose one of "
                    + " | ".join(METRICS))
    if metrics == "auto":
        metrics = ("tank" if scene_name.startswith("tank") else
                   "martin_moyce" if scene_name.startswith("martin_moyce") else "none")
    fixed_keys = {ov.split("=", 1)[0].strip() for ov in fixed}

    study = Study(path=path, name=name.strip(), source=source, scene_source=scene_source,
                  scene_text=scene_text, folder=(base_dir / Path(f)).resolve(), fixed=list(fixed),
                  axes=[], repeat=None, threads=threads, metrics=metrics)
    seen: dict[str, str] = {}

    def claim(key, where):
        if key in fixed_keys:
            raise _fail(source, where, f"{key} is also fixed in [study] set; keep it in one place")
        if key in seen:
            raise _fail(source, where, f"{key} is already an axis ({seen[key]}); a key may move "
                        "in one axis only (change keys together in one [[zip]])")
        seen[key] = where

    for name_, spec in _flatten(doc.get("axes", {})):
        where = f"[axes] {name_}"
        p = _param(name_, base, source, where)
        claim(name_, where)
        study.axes.append(([name_], [(v,) for v in _values(p, spec, base, source, where)]))
    for i, z in enumerate(doc.get("zip", [])):
        items = list(_flatten(z))
        if len(items) < 2:
            raise _fail(source, f"[[zip]] #{i}", "needs two or more keys that change together "
                        "(a single key is an [axes] entry)")
        keys, cols = [], []
        for name_, spec in items:
            where = f"[[zip]] #{i} {name_}"
            p = _param(name_, base, source, where)
            claim(name_, where)
            keys.append(name_)
            cols.append(_values(p, spec, base, source, where))
        lens = {len(c) for c in cols}
        if len(lens) > 1:
            raise _fail(source, f"[[zip]] #{i}", "its lists must have the same length (" + ", ".join(
                f"{k}: {len(c)}" for k, c in zip(keys, cols)) + ")")
        study.axes.append((keys, list(zip(*cols))))
    if "repeat" in doc:
        study.repeat = _repeat(doc["repeat"], base, source, claim)
    study.probes = [_probe(p, i, base, source) for i, p in enumerate(doc.get("probe", []))]
    names = [p.name for p in study.probes]
    if len(set(names)) < len(names):
        raise _fail(source, "[[probe]]", "two probes have the same name; give each its own")
    study.runs = expand(study)
    return study


def _base_scene(spec, base_dir: Path, source: str) -> tuple[str, str, str]:
    """(source for messages, TOML text, name) of the study's base scene."""
    if not isinstance(spec, str) or not spec.strip():
        raise _fail(source, "[study] scene", "expected a scene file path or a built-in name")
    known = builtin_scenes()
    p = base_dir / spec
    if spec in known and not p.is_file():
        if known[spec] is None:
            return "<builtin dambreak.toml>", loader.builtin_scene_text(), spec
        p = known[spec]
    if not p.is_file():
        raise _fail(source, "[study] scene", f"{spec!r}: no such scene file (looked for {p}); give "
                    "a path relative to the sweep file or a built-in name: " + ", ".join(known))
    try:
        return str(p), p.read_text(encoding="utf-8-sig"), p.stem
    except (OSError, UnicodeDecodeError) as e:
        raise _fail(source, "[study] scene", f"{p} cannot be read ({e})") from None


def _is_complete(name: str) -> bool:
    parts = name.split(".")
    return len(parts) >= (3 if parts[0] in ARRAY_TABLES else 2)


def _flatten(d: dict, prefix: str = ""):
    """(dotted name, value) pairs of an [axes] or [[zip]] table: TOML reads `fluid.spacing
    = [...]` as nested tables and `"fluid.spacing" = [...]` as one key; both are the
    parameter fluid.spacing. A table at a complete name is a range."""
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and not _is_complete(name):
            yield from _flatten(v, name + ".")
        else:
            yield name, v


def _param(name: str, base, source: str, where: str):
    parts = name.split(".")
    if parts[0] in ARRAY_TABLES and len(parts) == 3:
        table, idx, key = parts
        count = len(getattr(base, {"block": "blocks", "emitter": "emitters",
                                   "obstacle": "obstacles"}[table]))
        if not idx.isdigit() or int(idx) >= count:
            raise _fail(source, where, f"the scene has {count} [[{table}]] entries; use an index "
                        f"0..{max(count - 1, 0)}")
        p = BY_NAME.get(f"{table}.{key}")
    elif parts[0] in SINGLE_TABLES and len(parts) == 2:
        p = BY_NAME.get(name)
    else:
        p = None
    if p is None:
        hint = difflib.get_close_matches(name, sorted(BY_NAME), n=1)
        raise _fail(source, where, "unknown parameter" + (
            f"; did you mean {hint[0]}?" if hint else "; `sphsim params` lists them") +
            " (repeated tables take an index: block.0.seed)")
    if p.name == "output.path":
        raise _fail(source, where, "the study names each run's file itself; sweep another key")
    return p


def _clean(x: float) -> float:
    """A range value without the binary noise of its arithmetic (0.30000000000000004)."""
    return float(f"{x:.12g}")


def _values(p, spec, base, source: str, where: str) -> list:
    if isinstance(spec, dict):
        vals = _range(spec, source, where)
        if p.kind == "int":
            if not all(abs(v - round(v)) < 1e-9 for v in vals):
                raise _fail(source, where, f"{p.name} takes whole numbers; this range gives "
                            f"{vals}")
            vals = [int(round(v)) for v in vals]
        elif p.kind != "float":
            raise _fail(source, where, f"a range gives numbers, and {p.name} is not a number; "
                        "give a list of values")
    elif isinstance(spec, list):
        vals = spec
    else:
        raise _fail(source, where, f"expected a list of values, such as [1, 2], or a range "
                    f"{{start = .., stop = .., num = ..}}; got {spec!r}")
    if not vals:
        raise _fail(source, where, "the list of values is empty; give at least one")
    dim = base.dim
    for v in vals:
        # the loader's own check of one value, so the message is the one `--set` gives
        # (vectors take the base scene's dimension unless scene.dim itself is swept: each
        # run's whole scene is loaded later anyway)
        if p.kind in ("vec", "bools") and p.name != "scene.dim" and not isinstance(v, list):
            raise _fail(source, where, f"each value of {p.name} is a list of {dim} numbers; "
                        f"write the axis as a list of lists, such as [[0.0, -9.81], [0.0, -4.9]]")
        loader._check_value(p, v, dim, source, f"{where} = {_literal(v)}")
    return list(vals)


def _range(spec: dict, source: str, where: str) -> list[float]:
    bad = set(spec) - RANGE_KEYS
    if bad:
        raise _fail(source, where, f"unknown range key {sorted(bad)[0]!r}; a range is {{start, "
                    "stop, num}} (both ends), {start, stop, step} or {start, stop, num, log = true}")
    for k in ("start", "stop"):
        if k not in spec:
            raise _fail(source, where, f"the range needs {k}")
    if ("num" in spec) == ("step" in spec):
        raise _fail(source, where, "give the range either num (points, both ends included) or "
                    "step, not both and not neither")
    nums = {k: spec[k] for k in ("start", "stop", "step") if k in spec}
    for k, v in nums.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _fail(source, where, f"range {k} must be a finite number, got {v!r}")
    a, b = float(spec["start"]), float(spec["stop"])
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise _fail(source, where, "range log must be true or false")
    if "num" in spec:
        n = spec["num"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise _fail(source, where, f"range num must be a whole number of points, at least 1; "
                        f"got {n!r}")
        if n > MAX_RUNS:
            raise _fail(source, where, f"range num = {n} is more than {MAX_RUNS:,} points")
        if log:
            if a <= 0 or b <= 0:
                raise _fail(source, where, "a log range needs start and stop above 0")
            vals = np.geomspace(a, b, n) if n > 1 else np.array([a])
        else:
            vals = np.linspace(a, b, n) if n > 1 else np.array([a])
    else:
        if log:
            raise _fail(source, where, "log = true goes with num, not step")
        s = float(spec["step"])
        if s == 0 or (b - a) * s < 0:
            raise _fail(source, where, f"range step {s:g} does not lead from {a:g} to {b:g}")
        n = int(math.floor((b - a) / s + 1e-9)) + 1  # stop included when it is on the grid
        if n > MAX_RUNS:
            raise _fail(source, where, f"the range has {n:,} points, more than {MAX_RUNS:,}")
        vals = a + s * np.arange(n)
    return [_clean(v) for v in vals]


def _repeat(r: dict, base, source: str, claim) -> dict:
    count = r.get("count")
    seeds = r.get("seeds")
    if seeds is not None:
        if not isinstance(seeds, list) or not seeds or not all(
                isinstance(s, int) and not isinstance(s, bool) for s in seeds):
            raise _fail(source, "[repeat] seeds", "expected a list of whole numbers")
        if count is not None and count != len(seeds):
            raise _fail(source, "[repeat] count", f"is {count} but seeds has {len(seeds)} "
                        "values; give one of them")
        count = len(seeds)
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise _fail(source, "[repeat] count", f"expected a whole number of repeats, at least 1; "
                    f"got {count!r}")
    seeds = list(seeds) if seeds is not None else list(range(count))
    key = r.get("key")
    if key is not None:
        if not isinstance(key, str):
            raise _fail(source, "[repeat] key", "expected a parameter name such as block.0.seed")
        where = f"[repeat] key {key}"
        p = _param(key, base, source, where)
        if p.kind != "int":
            raise _fail(source, where, f"{key} is not a whole-number parameter; seeds go to one "
                        "(block.N.seed)")
        claim(key, where)
        for s in seeds:
            loader._check_value(p, s, base.dim, source, f"[repeat] seeds {s}")
    return dict(count=count, key=key, seeds=seeds)


def _probe(p: dict, i: int, base, source: str) -> Probe:
    where = f"[[probe]] #{i}"
    name = p.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name or ""):
        raise _fail(source, f"{where} name", "expected a name of letters, digits, _ . or -")
    fld = p.get("field", "pressure")
    if fld not in PROBE_FIELDS or (fld == "velocity_z" and base.dim == 2):
        raise _fail(source, f"{where} field", f"{fld!r} is not a probe field; choose one of " +
                    " | ".join(k for k in PROBE_FIELDS if base.dim == 3 or k != "velocity_z"))
    at = p.get("at")
    if (not isinstance(at, list) or len(at) != base.dim or
            not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in at)):
        raise _fail(source, f"{where} at", f"expected the probe's position, a list of {base.dim} "
                    "numbers (m)")
    t = p.get("time")
    if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or t < 0):
        raise _fail(source, f"{where} time", "expected a scene time in s (0 or more); leave it "
                    "out for the last frame")
    return Probe(name, fld, [float(x) for x in at], None if t is None else float(t))


# ---------------------------------------------------------------------------
# the runs


def _literal(v) -> str:
    """A value as TOML (what --set reads back)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_literal(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _shown(v) -> str:
    """A value as a file name shows it."""
    if isinstance(v, (list, tuple)):
        return ",".join(_shown(x) for x in v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v).lower() if isinstance(v, bool) else str(v)


def run_hash(scene, repeat: int | None) -> str:
    """SHA-256 (hex) of what makes a run: every resolved parameter but output.path, and the
    repeat index."""
    params = {k: v for k, v in scene.resolved().items() if k != "output.path"}
    doc = json.dumps({"parameters": params, "repeat": repeat}, sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()


def file_name(values: dict, repeat: int | None, digest: str) -> str:
    parts = [f"{k}={_shown(v)}" for k, v in values.items()]
    if repeat is not None:
        parts.append(f"r{repeat}")
    stem = NAME_CHARS.sub("-", "_".join(parts))[:120] or "run"
    return f"{stem}_{digest[:10]}.h5"


def output_bytes(sc, particles: int) -> int:
    """Uncompressed size of a run's frames (as Simulation.summary estimates it)."""
    frames = int(math.floor(sc["time.duration"] / sc["output.interval"] + 1e-9)) + 1
    fields = sc["output.fields"]
    per = sum({"position": sc.dim, "velocity": sc.dim, "density": 1, "pressure": 1}.get(f, 0)
              for f in fields) * np.dtype(sc["output.precision"]).itemsize + 8 * ("id" in fields)
    return int(frames * particles * per)


def expand(study: Study) -> list[Run]:
    """Every run of the study (the axes' Cartesian product, then the repeats), each loaded
    and checked as a whole scene, with its hash and file name."""
    from ..solver.simulation import check_size

    total = 1
    for _, vals in study.axes:
        total *= len(vals)
    total *= study.repeat["count"] if study.repeat else 1
    if total > MAX_RUNS:
        raise _fail(study.source, "", f"the study has {total:,} runs, more than {MAX_RUNS:,}; "
                    "split it")
    reps = ([(k, s) for k, s in enumerate(study.repeat["seeds"])] if study.repeat else [(None, None)])
    runs, names = [], {}
    for combo in itertools.product(*[vals for _, vals in study.axes], reps):
        values = {}
        for (keys, _), point in zip(study.axes, combo[:-1]):
            values.update(zip(keys, point))
        rep, seed = combo[-1]
        ov = [f"{k}={_literal(v)}" for k, v in values.items()]
        if study.repeat and study.repeat["key"]:
            ov.append(f"{study.repeat['key']}={seed}")
        try:
            sc = loader.parse_scene(study.scene_text, study.scene_source, study.fixed + ov)
            particles = check_size(sc)
        except SceneError as e:
            shown = ", ".join(f"{k} = {_literal(v)}" for k, v in values.items()) or "the base scene"
            raise SceneError(f"{study.source}: run {len(runs)} ({shown}"
                             f"{'' if rep is None else f', repeat {rep}'}): {e}") from None
        digest = run_hash(sc, rep)
        name = file_name(values, rep, digest)
        if digest in names:
            raise _fail(study.source, "", f"runs {names[digest]} and {len(runs)} are the same run "
                        "(every parameter equal); remove the duplicate axis value")
        names[digest] = len(runs)
        runs.append(Run(len(runs), values, rep, study.fixed + ov, sc, digest, name, particles,
                        output_bytes(sc, particles)))
    return runs


def repeat_warning(study: Study) -> str | None:
    """Repeats that set a block's seed while that block has no jitter are the same run."""
    r = study.repeat
    if not r or not r["key"] or not r["key"].startswith("block."):
        return None
    idx = int(r["key"].split(".")[1])
    if all(run.scene.blocks[idx]["jitter"] == 0 for run in study.runs):
        return (f"{r['key']} seeds the jitter of block {idx}, which has none: the {r['count']} "
                f"repeats will be equal; set block.{idx}.jitter (a fraction of the spacing)")
    return None
