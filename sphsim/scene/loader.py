"""Scene loading: TOML text -> validated, resolved Scene.

Everything is checked against the table in params.py. A mistake raises
SceneError with one message naming the file, the table, the key and the fix.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import stat
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import SceneError
from ..physics.kernels import lattice_sum
from .particles import Emitter
from .params import (ARRAY_TABLES, AUTO, BY_NAME, FIELDS, MAX_MAGNITUDE, PARAMS, REQUIRED, SINGLE_TABLES,
                     Param, table_params)

BUILTIN_DAMBREAK = "dambreak.toml"
MAX_SCENE_BYTES = 1 << 20  # a scene is a page of TOML; more is not a scene (/dev/zero)


@dataclass
class Scene:
    """A validated scene with every parameter resolved (SI units)."""

    source: str  # file name (or "<builtin dambreak>") used in messages
    text: str  # the TOML text as given
    values: dict[str, Any]  # "table.key" -> value, single tables
    blocks: list[dict[str, Any]] = field(default_factory=list)
    emitters: list[dict[str, Any]] = field(default_factory=list)
    obstacles: list[dict[str, Any]] = field(default_factory=list)
    probes: list[dict[str, Any]] = field(default_factory=list)  # [[probe]]
    gauges: list[dict[str, Any]] = field(default_factory=list)  # [[gauge]]
    forces: list[dict[str, Any]] = field(default_factory=list)  # [[force]]
    overrides: list[str] = field(default_factory=list)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    @property
    def dim(self) -> int:
        return self.values["scene.dim"]

    def resolved(self) -> dict[str, Any]:
        """Every resolved parameter as plain JSON-able data (stored in the output)."""
        out: dict[str, Any] = dict(self.values)
        for table, items in (("block", self.blocks), ("emitter", self.emitters),
                             ("obstacle", self.obstacles), ("probe", self.probes),
                             ("gauge", self.gauges), ("force", self.forces)):
            for i, item in enumerate(items):
                for k, v in item.items():
                    out[f"{table}.{i}.{k}"] = v
        return out

    def with_overrides(self, overrides: list[str]) -> "Scene":
        """A new Scene with `table.key=value` overrides applied to the original text."""
        return parse_scene(self.text, self.source, list(self.overrides) + list(overrides))


def _shown(text: str) -> str:
    """A name or value from the user as the message shows it: as written, or quoted with
    escapes (repr) where it holds a line break or another unprintable character, so the
    message stays one line and says exactly what was written."""
    return text if text.isprintable() else repr(text)


def _fail(source: str, where: str, msg: str) -> SceneError:
    loc = f"{source}: {where}: " if where else f"{source}: "
    return SceneError(loc + msg)


def builtin_scene_text(name: str = BUILTIN_DAMBREAK) -> str:
    return resources.files("sphsim").joinpath("scenes", name).read_text()


def builtin_scenes_dir() -> Path:
    """The folder of the scenes shipped in the package (sphsim/scenes/*.toml)."""
    return Path(__file__).resolve().parents[1] / "scenes"


def builtin_scene_names() -> list[str]:
    """Names of the shipped scenes, for `sphsim run NAME` (dambreak, tank2d, ...)."""
    return sorted(p.stem for p in builtin_scenes_dir().glob("*.toml"))


def load_scene(path: str | Path | None = None, overrides: list[str] | None = None) -> Scene:
    """Load a scene file and apply `table.key=value` overrides. path: a TOML file, the
    name of a shipped scene (`martin_moyce_2d`, see builtin_scene_names(); a file of that
    name in the working folder comes first), or None for the built-in dam break."""
    if path is None:
        return parse_scene(builtin_scene_text(), "<builtin dambreak.toml>", overrides or [])
    p = Path(path)
    name = str(path)
    if not p.exists() and "/" not in name and os.sep not in name:
        stem = name[:-5] if name.endswith(".toml") else name
        if stem in builtin_scene_names():
            return parse_scene(builtin_scene_text(f"{stem}.toml"), f"<builtin {stem}.toml>",
                               overrides or [])
    if not p.exists():
        raise SceneError(f"{p}: no such scene file. Give the path of a .toml scene, or the name "
                         f"of a shipped one: {', '.join(builtin_scene_names())}.")
    if p.is_dir():
        raise SceneError(f"{p}: is a folder, not a scene file. Give the path of a .toml scene.")
    try:
        st = p.stat()  # (stat does not open: a FIFO would block an open until written to)
    except OSError as e:
        raise SceneError(f"{p}: cannot be read ({e.strerror or e}). Give a readable UTF-8 TOML "
                         "file.") from None
    if not stat.S_ISREG(st.st_mode):
        raise SceneError(f"{p}: is not a regular file (a device, FIFO or socket). Give the path "
                         "of a .toml scene file.")
    if st.st_size > MAX_SCENE_BYTES:
        raise SceneError(f"{p}: is {st.st_size:,} bytes; a scene file is at most "
                         f"{MAX_SCENE_BYTES:,} bytes of TOML. Give the path of a .toml scene.")
    try:
        with open(p, "rb") as fh:
            raw = fh.read(MAX_SCENE_BYTES + 1)  # (bounded: the file may grow after the check)
        if len(raw) > MAX_SCENE_BYTES:
            raise SceneError(f"{p}: is more than {MAX_SCENE_BYTES:,} bytes; a scene file is "
                             "TOML text. Give the path of a .toml scene.")
        text = raw.decode("utf-8-sig")  # a byte-order mark (Windows editors) is dropped
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(f"{p}: cannot be read ({e}). Give a readable UTF-8 TOML file.") from None
    return parse_scene(text, str(p), overrides or [])


def parse_scene(text: str, source: str = "<scene>", overrides: list[str] | None = None) -> Scene:
    """A Scene from TOML text: validated against the parameter table (params.py), every
    default resolved, `table.key=value` overrides applied on top (as `--set` does). source
    names the text in messages. Raises SceneError (one line: where and how to fix)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise _fail(source, "", f"TOML syntax error: {e}. Fix the syntax at that line "
                                "(strings need quotes, tables look like [fluid]).") from None
    fl = raw.get("fluid", {})
    if isinstance(fl, dict) and "h" in fl and "h_ratio" in fl:
        raise _fail(source, "[fluid]", "give either h (m) or h_ratio (h / spacing), not both: "
                    "h would win and h_ratio be ignored")
    overrides = list(overrides or [])
    for ov in overrides:
        _apply_override(raw, ov, source)
    try:
        scene = _validate(raw, text, source)
    except SceneError as e:
        if not overrides:
            raise
        # the value at fault may come from the command line, not the file: say so
        raise SceneError(f"{e} (with --set {' --set '.join(map(_shown, overrides))})") from None
    scene.overrides = overrides
    return scene


def scene_from_dict(tables: dict, overrides: list[str] | None = None,
                    source: str = "<dict>") -> Scene:
    """A Scene from a dict of tables, as the TOML would read: {"scene": {"dim": 2},
    "domain": {"hi": [1.0, 0.6]}, ..., "block": [{"lo": [...], "hi": [...]}]} (a list of
    dicts is a repeated table). The dict is written as TOML text first, so the output file's
    /scene holds a text that loads to the same scene."""
    return parse_scene(toml_text(tables), source, overrides)


def toml_text(tables: dict) -> str:
    """TOML text of {table: {key: value}} (a list of dicts: an array of tables [[table]])."""
    import json

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)  # (a JSON string is a TOML basic string)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, float):
            return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
        if isinstance(v, int):
            return str(v)
        if hasattr(v, "tolist"):  # numpy scalars and arrays
            return value(v.tolist())
        raise SceneError(f"{v!r} ({type(v).__name__}) cannot be a scene value: use numbers, "
                         "strings, booleans and lists of them")

    if not isinstance(tables, dict):
        raise SceneError(f"a scene is a dict of tables, not {type(tables).__name__}")
    out = []
    for name, body in tables.items():
        items = body if isinstance(body, list) else [body]
        for item in items:
            if not isinstance(item, dict):
                raise SceneError(f"[{name}]: expected a table (a dict), got {type(item).__name__}")
            out.append(f"[[{name}]]" if isinstance(body, list) else f"[{name}]")
            out += [f"{json.dumps(str(k))} = {value(v)}" for k, v in item.items()]
            out.append("")
    return "\n".join(out)


# ---------------------------------------------------------------------------
# overrides


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads("v = " + text)["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare string such as out.h5


def _apply_override(raw: dict, ov: str, source: str) -> None:
    if "=" not in ov:
        raise SceneError(f"--set {ov!r}: expected table.key=value, e.g. --set fluid.spacing=0.01")
    if not ov.isprintable():  # a line break would let the value add TOML of its own
        raise SceneError(f"--set {ov!r}: holds a line break or another control character; give "
                         "one table.key=value per --set")
    name, value = ov.split("=", 1)
    parts = name.strip().split(".")
    where = f"--set {_shown(name.strip())}"
    if len(parts) == 2 and parts[0] in SINGLE_TABLES:
        table, key = parts
        raw.setdefault(table, {})
        if not isinstance(raw[table], dict):
            raise SceneError(f"{where}: [{table}] is not a table in {source}")
        raw[table][key] = _parse_value(value.strip())
        if table == "fluid" and key in ("h", "h_ratio"):
            # the one given on the command line sets the smoothing radius; the file's other
            # way of giving it goes
            raw[table].pop("h_ratio" if key == "h" else "h", None)
    elif len(parts) == 3 and parts[0] in ARRAY_TABLES:
        table, idx, key = parts
        items = raw.get(table, [])
        if not isinstance(items, list):
            raise SceneError(f"{where}: [{table}] in {source} must be written [[{table}]] (it may "
                             "repeat)")
        if not idx.isdigit() or int(idx) >= len(items):
            raise SceneError(f"{where}: the scene has {len(items)} [[{table}]] entries; "
                             f"use an index 0..{max(len(items) - 1, 0)}")
        items[int(idx)][key] = _parse_value(value.strip())
    else:
        names = sorted(BY_NAME)
        hint = difflib.get_close_matches(name.strip(), names, n=1)
        raise SceneError(f"{where}: unknown parameter" +
                         (f"; did you mean {hint[0]}?" if hint else
                          "; see `sphsim params` for the list") +
                         " (repeated tables take an index: block.0.lo)")


# ---------------------------------------------------------------------------
# validation of one value


def _check_value(p: Param, v: Any, dim: int, source: str, where: str) -> Any:
    def bad(msg):
        return _fail(source, where, msg)

    def number(x, what="a number"):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise bad(f"expected {what}, got {x!r} ({_tname(x)}); unit: {p.unit}")
        x = float(x)
        if not math.isfinite(x):
            raise bad(f"must be finite, got {x}; give a number in {p.unit}")
        if abs(x) > MAX_MAGNITUDE:
            raise bad(f"{x:g} is too large: every number in a scene is at most "
                      f"{MAX_MAGNITUDE:g} in size ({p.unit})")
        return x

    def in_range(x):
        if p.lo is not None and (x < p.lo or (p.lo_open and x == p.lo)):
            raise bad(f"{x:g} is out of range {p.range_text()}; give a value "
                      f"{'above' if p.lo_open else 'of at least'} {p.lo:g} ({p.unit})")
        if p.hi is not None and x > p.hi:
            raise bad(f"{x:g} is out of range {p.range_text()}; give a value of at most "
                      f"{p.hi:g} ({p.unit})")
        return x

    if p.kind == "float":
        return in_range(number(v))
    if p.kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                raise bad(f"expected a whole number, got {v!r} ({_tname(v)})")
        if p.choices and v not in p.choices:
            raise bad(f"{v} is not allowed; choose one of {p.range_text()}")
        in_range(v)
        return v
    if p.kind == "bool":
        if not isinstance(v, bool):
            raise bad(f"expected true or false, got {v!r} ({_tname(v)})")
        return v
    if p.kind == "str":
        if not isinstance(v, str):
            raise bad(f"expected a string in quotes, got {v!r} ({_tname(v)})")
        if p.choices and v not in p.choices:
            hint = difflib.get_close_matches(v, [str(c) for c in p.choices], n=1)
            raise bad(f"{v!r} is not allowed; choose one of {p.range_text()}" +
                      (f" (did you mean {hint[0]!r}?)" if hint else ""))
        return v
    if p.kind in ("vec", "bools"):
        if not isinstance(v, list) or len(v) != dim:
            raise bad(f"expected a list of {dim} {'numbers' if p.kind == 'vec' else 'booleans'} "
                      f"(scene.dim = {dim}), got {v!r}")
        if p.kind == "bools":
            if not all(isinstance(x, bool) for x in v):
                raise bad(f"expected {dim} booleans such as [false, true], got {v!r}")
            return list(v)
        return [in_range(number(x, "numbers")) for x in v]
    if p.kind == "list[str]":
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise bad(f"expected a list of strings, got {v!r}")
        for x in v:
            if x not in p.choices:
                raise bad(f"{x!r} is not a field; choose from {p.range_text()}")
        return list(v)
    raise AssertionError(p.kind)


def _tname(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
            dict: "table"}.get(type(v), type(v).__name__)


def _read_table(items: dict, table: str, dim: int, source: str, where: str) -> dict[str, Any]:
    params = {p.key: p for p in table_params(table)}
    if not isinstance(items, dict):
        raise _fail(source, where, f"expected a table, got {_tname(items)}")
    out: dict[str, Any] = {}
    for key in items:
        if key not in params:
            hint = difflib.get_close_matches(key, list(params), n=1)
            raise _fail(source, f"{where} {_shown(key)}",
                        "unknown key" + (f"; did you mean '{hint[0]}'?" if hint else
                                         f"; valid keys: {', '.join(params)}"))
    for key, p in params.items():
        if key in items:
            out[key] = _check_value(p, items[key], dim, source, f"{where} {key}")
        elif p.default is REQUIRED:
            raise _fail(source, f"{where} {key}",
                        f"missing; add `{key} = ...` ({p.meaning} Unit: {p.unit})")
        else:
            out[key] = list(p.default) if isinstance(p.default, tuple) else p.default
    return out


# ---------------------------------------------------------------------------
# whole-scene validation and derived values


def _validate(raw: dict, text: str, source: str) -> Scene:
    for table in raw:
        item = raw[table]
        is_table = isinstance(item, dict) or (isinstance(item, list) and item and
                                              all(isinstance(x, dict) for x in item))
        if table not in SINGLE_TABLES + ARRAY_TABLES and not is_table:
            homes = [p.table for p in PARAMS if p.key == table]
            raise _fail(source, _shown(table), "is a key outside any table; put it under its table " +
                        (f"header: [{homes[0]}]" if homes else
                         f"header, one of: {', '.join(SINGLE_TABLES + ARRAY_TABLES)}"))
        if table not in SINGLE_TABLES + ARRAY_TABLES:
            hint = difflib.get_close_matches(table, SINGLE_TABLES + ARRAY_TABLES, n=1)
            raise _fail(source, f"[{_shown(table)}]", "unknown table" +
                        (f"; did you mean [{hint[0]}]?" if hint else
                         f"; valid tables: {', '.join(SINGLE_TABLES + ARRAY_TABLES)}"))
    for table in ARRAY_TABLES:
        if table in raw and not isinstance(raw[table], list):
            raise _fail(source, f"[{table}]", f"must be written [[{table}]] (it may repeat)")
    for table in SINGLE_TABLES:
        if table in raw and isinstance(raw[table], list):
            raise _fail(source, f"[[{table}]]", f"must be written [{table}] (it appears once)")

    dim_raw = raw.get("scene", {}).get("dim", 3) if isinstance(raw.get("scene", {}), dict) else 3
    dim = _check_value(BY_NAME["scene.dim"], dim_raw, 3, source, "[scene] dim")
    values: dict[str, Any] = {}
    for table in SINGLE_TABLES:
        t = _read_table(raw.get(table, {}), table, dim, source, f"[{table}]")
        values.update({f"{table}.{k}": v for k, v in t.items()})
    lists = {table: [_read_table(item, table, dim, source, f"[[{table}]] #{i}")
                     for i, item in enumerate(raw.get(table, []))] for table in ARRAY_TABLES}
    scene = Scene(source, text, values, lists["block"], lists["emitter"], lists["obstacle"],
                  lists["probe"], lists["gauge"], lists["force"])
    _resolve(scene)
    return scene


def _box_overlap(alo, ahi, blo, bhi) -> bool:
    return all(a0 < b1 and b0 < a1 for a0, a1, b0, b1 in zip(alo, ahi, blo, bhi))


def _resolve(sc: Scene) -> None:
    v, dim, src = sc.values, sc.dim, sc.source
    fail = lambda where, msg: _fail(src, where, msg)  # noqa: E731
    if v["domain.lo"] is None:
        v["domain.lo"] = [0.0] * dim
    if v["domain.periodic"] is None:
        v["domain.periodic"] = [False] * dim
    if v["gravity.g"] is None:
        v["gravity.g"] = [0.0, -9.81] + [0.0] * (dim - 2)
    lo, hi = v["domain.lo"], v["domain.hi"]
    for a in range(dim):
        if hi[a] <= lo[a]:
            raise fail("[domain] hi", f"hi[{a}] = {hi[a]:g} must be above lo[{a}] = {lo[a]:g}")
    if v["solver.scheme"] == "dfsph" and v["forces.pressure"] != "variational":
        # (its solve reads the packed rows' pressure term as p / rho^2)
        raise fail("[forces] pressure", f"'{v['forces.pressure']}' cannot be used with "
                   "solver.scheme = 'dfsph': its pressure solve is built on the 'variational' "
                   "form. Set forces.pressure = 'variational' (the default) or leave it out.")
    s = v["fluid.spacing"]
    if v["fluid.h"] is None:
        v["fluid.h"] = v["fluid.h_ratio"] * s
    h = v["fluid.h"]
    if h <= s:  # the kernels vanish at r = h: at h = spacing the lattice has no neighbours
        raise fail("[fluid] h", f"the smoothing radius h = {h:g} m is "
                   f"{'below' if h < s else 'equal to'} the spacing {s:g} m: "
                   "particles would have no neighbours. Use h > spacing (typically 2 to 2.5 x "
                   "the spacing: the shipped scenes use 2, the 2D Martin & Moyce column 2.5).")
    hr_max = BY_NAME["fluid.h_ratio"].hi  # an explicit h obeys h_ratio's range too
    if h > hr_max * s * (1 + 1e-12):
        ball = (4 / 3 * math.pi if dim == 3 else math.pi) * (h / s) ** dim  # lattice points in h
        raise fail("[fluid] h", f"the smoothing radius h = {h:g} m is {h / s:.4g} x the spacing "
                   f"{s:g} m, more than {hr_max:g} x: each particle would have about {ball:.3g} "
                   "neighbours. Scale fluid.h with the spacing, or leave it out and set "
                   "fluid.h_ratio (typically 2 to 2.5).")
    v["fluid.h_ratio"] = h / s
    lattice = lattice_sum(dim, s, h, v["kernel.density"])
    if v["fluid.rest_density"] is None:
        v["fluid.rest_density"] = 1000.0 if v["fluid.mass"] is None else v["fluid.mass"] * lattice
    if v["fluid.mass"] is None:
        v["fluid.mass"] = v["fluid.rest_density"] / lattice
    if v["fluid.particle_radius"] is None:
        v["fluid.particle_radius"] = 0.5 * s
    for a in range(dim):
        if v["domain.periodic"][a] and (hi[a] - lo[a]) < 3 * h:
            raise fail("[domain] periodic", f"periodic axis {a} is {hi[a] - lo[a]:g} m long; it "
                       f"must be at least 3 h = {3 * h:g} m")
    out = v["output.path"]
    if not out.strip() or not out.isprintable():
        raise fail("[output] path", f"{out!r} is not a usable file name: give a name without "
                   "control characters (such as NUL or a line break), e.g. \"out.h5\"")
    if v["output.fields"] and "position" not in v["output.fields"]:
        v["output.fields"] = ["position"] + v["output.fields"]
    v["output.fields"] = [f for f in FIELDS if f in v["output.fields"]]

    # geometry
    for i, ob in enumerate(sc.obstacles):
        for a in range(dim):
            if ob["hi"][a] <= ob["lo"][a]:
                raise fail(f"[[obstacle]] #{i} hi", f"hi[{a}] must be above lo[{a}]")
        if not _box_overlap(ob["lo"], ob["hi"], lo, hi):
            raise fail(f"[[obstacle]] #{i}", "lies outside the domain; move it inside "
                       f"[domain] lo={lo} hi={hi}")
    for i, b in enumerate(sc.blocks):
        where = f"[[block]] #{i}"
        if b["velocity"] is None:
            b["velocity"] = [0.0] * dim
        for a in range(dim):
            if b["hi"][a] <= b["lo"][a]:
                raise fail(f"{where} hi", f"hi[{a}] = {b['hi'][a]:g} must be above lo[{a}] = "
                           f"{b['lo'][a]:g}")
            if b["lo"][a] < lo[a] - 1e-9 * (hi[a] - lo[a]) or b["hi"][a] > hi[a] + 1e-9 * (hi[a] - lo[a]):
                raise fail(where, f"lies outside the domain on axis {a}: block {b['lo'][a]:g}.."
                           f"{b['hi'][a]:g} m, domain {lo[a]:g}..{hi[a]:g} m; move or shrink it")
            if b["hi"][a] - b["lo"][a] < s * (1 - 1e-9):
                raise fail(where, f"is thinner than the spacing on axis {a} "
                           f"({b['hi'][a] - b['lo'][a]:g} m < {s:g} m) and holds no particles; "
                           "make it at least one spacing thick")
        for j, ob in enumerate(sc.obstacles):
            if _box_overlap(b["lo"], b["hi"], ob["lo"], ob["hi"]):
                raise fail(where, f"overlaps obstacle #{j}; particles cannot start inside an "
                           "obstacle: move or split the block")
        for j, other in enumerate(sc.blocks[:i]):
            # (a shared face is fine: the lattices are cut at the faces)
            if _box_overlap(b["lo"], b["hi"], other["lo"], other["hi"]):
                raise fail(where, f"overlaps [[block]] #{j}: the particles of both would start "
                           "on top of each other (twice the rest density there); make the blocks "
                           "touch at most, or merge them into one")
    for i, e in enumerate(sc.emitters):
        where = f"[[emitter]] #{i}"
        n = math.sqrt(sum(x * x for x in e["direction"]))
        if n == 0:
            raise fail(f"{where} direction", "must not be the zero vector; give the direction "
                       "of the stream, e.g. [1.0, 0.0" + ", 0.0" * (dim - 2) + "]")
        e["direction"] = [x / n for x in e["direction"]]
        p = e["position"]
        if any(p[a] - e["radius"] < lo[a] or p[a] + e["radius"] > hi[a] for a in range(dim)):
            raise fail(where, f"nozzle (position {p}, radius {e['radius']:g} m) is not inside the "
                       "domain; move it inside")
        for j, ob in enumerate(sc.obstacles):
            if all(ob["lo"][a] <= p[a] <= ob["hi"][a] for a in range(dim)):
                raise fail(where, f"nozzle is inside obstacle #{j}; move it out")
        for j, b in enumerate(sc.blocks):
            if all(b["lo"][a] < p[a] < b["hi"][a] for a in range(dim)):
                raise fail(where, f"nozzle (position {p}) is inside [[block]] #{j}: it would emit "
                           "particles on top of the block's; move it out of the block")
        if e["stop"] <= e["start"]:
            raise fail(f"{where} stop", "must be after start")
        if e["radius"] < 0.5 * s:
            raise fail(f"{where} radius", f"{e['radius']:g} m is below half the spacing; the "
                       "nozzle would emit nothing. Use radius >= spacing / 2")
    if not sc.blocks and not sc.emitters:
        raise fail("", "the scene has no particles: add a [[block]] (a box of fluid) or an "
                   "[[emitter]] (a stream)")
    if not sc.blocks:
        duration = v["time.duration"]
        if all(Emitter(e, s).capacity(duration) == 0 or e["start"] >= duration for e in sc.emitters):
            raise fail("[[emitter]]", "the scene has no particles: there is no [[block]] and no "
                       f"emitter emits before the run ends (time.duration = {duration:g} s); start "
                       "an emitter earlier (start), raise its max_particles above one nozzle "
                       "layer, or add a [[block]]")

    _check_probes(sc)

    # equation of state and sound speed
    g = math.sqrt(sum(x * x for x in v["gravity.g"]))
    model = v["eos.model"]
    if model == "tait" and v["eos.k"] is not None:
        raise fail("[eos] k", "is used only with model = 'linear'; for 'tait' give "
                   "eos.sound_speed (m/s)")
    if model == "linear" and v["eos.k"] is not None:
        if v["eos.sound_speed"] is not None:
            raise fail("[eos]", "give either k or sound_speed for the linear EOS, not both")
        v["eos.sound_speed"] = math.sqrt(v["eos.k"])
    if v["eos.sound_speed"] is None:
        vmax = max([math.sqrt(sum(x * x for x in b["velocity"])) for b in sc.blocks] +
                   [e["speed"] for e in sc.emitters] + [0.0])
        height = 0.0
        if g > 0:
            up = [-x / g for x in v["gravity.g"]]
            tops = [sum(b["hi"][a] * up[a] for a in range(dim)) for b in sc.blocks]
            tops += [sum(e["position"][a] * up[a] for a in range(dim)) for e in sc.emitters]
            floor = sum((lo[a] if up[a] >= 0 else hi[a]) * up[a] for a in range(dim))
            height = max(tops) - floor if tops else 0.0
        vref = max(math.sqrt(2 * g * height), vmax)
        if vref <= 0:
            raise fail("[eos] sound_speed", "cannot choose a default: nothing moves and there "
                       "is no gravity. Give eos.sound_speed (m/s) or eos.k (linear)")
        v["eos.sound_speed"] = 10.0 * vref
    if model == "linear" and v["eos.k"] is None:
        v["eos.k"] = v["eos.sound_speed"] ** 2
    if v["density.diffusion"] != "none" and v["density.method"] != "continuity":
        raise fail("[density] diffusion", f"'{v['density.diffusion']}' needs the continuity "
                   "equation: set density.method = 'continuity' (a summed density has no "
                   "time derivative to diffuse)")
    if v["density.method"] == "continuity" and any(v["domain.periodic"]):
        raise fail("[density] method", "'continuity' is not supported with periodic axes "
                   "(domain.periodic) yet; use 'summation' there")
    vm = v["viscosity.model"]
    if vm != "mueller" and v["viscosity.epsilon"] != 0:
        raise fail("[viscosity] epsilon", "is used only with model = 'mueller'; set that model "
                   "or remove epsilon")
    if vm != "morris" and v["viscosity.nu"] != 0:
        raise fail("[viscosity] nu", "is used only with model = 'morris'; set that model or "
                   "remove nu")
    if v["time.dt_min"] > v["time.dt_max"]:
        raise fail("[time] dt_min", f"{v['time.dt_min']:g} s must not exceed dt_max = "
                   f"{v['time.dt_max']:g} s; lower dt_min or raise dt_max")


def _check_probes(sc: Scene) -> None:
    """[[probe]], [[gauge]] and [[force]]: names fit for a dataset and unique, points inside
    the domain, a force patch on a wall of the domain."""
    v, dim, src = sc.values, sc.dim, sc.source
    lo, hi = v["domain.lo"], v["domain.hi"]
    items = ([("probe", i, p) for i, p in enumerate(sc.probes)] +
             [("gauge", i, p) for i, p in enumerate(sc.gauges)] +
             [("force", i, p) for i, p in enumerate(sc.forces)])
    if items and any(v["domain.periodic"]):
        raise _fail(src, f"[[{items[0][0]}]] #0", "probes, gauges and forces are not supported "
                    "with periodic axes (domain.periodic); remove them or the periodic axes")
    seen: dict[str, str] = {}
    for table, i, p in items:
        where = f"[[{table}]] #{i}"
        name = p["name"]
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name) or name in (".", ".."):
            raise _fail(src, f"{where} name", f"{_shown(name)!r} is not a usable name; use "
                        "letters, digits, _ . or - (it names the dataset /probes/NAME)")
        if name in ("time", "step"):
            raise _fail(src, f"{where} name", f"{name!r} is reserved (/probes/{name} holds the "
                        "sample times); choose another name")
        if name in seen:
            raise _fail(src, f"{where} name", f"{name!r} is also the name of {seen[name]}; give "
                        "each probe, gauge and force its own name")
        seen[name] = where
        if table == "probe" and p["field"] == "velocity_z" and dim == 2:
            raise _fail(src, f"{where} field", "'velocity_z' does not exist in a 2D scene; "
                        "choose velocity_x, velocity_y, speed, pressure or density")
        if table in ("probe", "gauge"):
            at = p["at"]
            for a in range(dim):
                if not lo[a] <= at[a] <= hi[a]:
                    raise _fail(src, f"{where} at", f"at[{a}] = {at[a]:g} m is outside the domain "
                                f"({lo[a]:g}..{hi[a]:g} m on axis {a}); move the {table} inside")
        else:
            flat = [a for a in range(dim) if p["lo"][a] == p["hi"][a]]
            if len(flat) != 1:
                raise _fail(src, where, f"lo = {p['lo']} and hi = {p['hi']} must be equal on "
                            "exactly one axis (the wall's) and apart on the others: the patch "
                            f"is a {'segment' if dim == 2 else 'rectangle'} on a wall")
            w = flat[0]
            tol = 1e-9 * (hi[w] - lo[w])
            if abs(p["lo"][w] - lo[w]) > tol and abs(p["lo"][w] - hi[w]) > tol:
                raise _fail(src, f"{where} lo", f"the patch lies at {p['lo'][w]:g} m on axis {w}, "
                            f"not on a wall of the domain (walls at {lo[w]:g} and {hi[w]:g} m); "
                            "put it on one")
            for a in range(dim):
                if a != w and (p["hi"][a] < p["lo"][a] or p["lo"][a] < lo[a] - 1e-9 or
                               p["hi"][a] > hi[a] + 1e-9):
                    raise _fail(src, f"{where} hi", f"on axis {a} the patch {p['lo'][a]:g}.."
                                f"{p['hi'][a]:g} m must run upwards and stay on the domain's wall "
                                f"({lo[a]:g}..{hi[a]:g} m)")
