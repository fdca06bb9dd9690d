"""Bad input everywhere: fuzzed scenes, output paths that fail, damaged files to --resume.

- The scene loader, fed hypothesis-generated TOML (random tables, keys, types and
  values: NaN, inf, negative, huge, nested tables and arrays, and mutations of
  valid scenes), either returns a Scene or raises SceneError, never anything
  else. Most examples call `parse_scene` directly (fast); a handful go through
  the command line, which must exit 2 with one line on stderr, no traceback and
  no output file.
- A scene too large for the machine is refused as bad input (exit 2), not a
  MemoryError.
- Output problems: a folder that does not exist or is not writable and an
  existing file are refused before any work (exit 2, the existing file left
  as it was unless --overwrite); a write that fails mid-run (HDF5 dataset
  writes monkeypatched to raise OSError, as a full disk does) stops the run
  with exit status 4 and the frames written before it stay readable.
- A damaged, truncated or foreign file given to --resume: a clear message
  (exit 2) and the file left byte for byte as it was.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import (CONFIGS, assert_same_frames, read_frames, small_scene, status_of, toml_text,
                      write_scene)
from sphsim.errors import SceneError
from sphsim.scene.params import ARRAY_TABLES, PARAMS, SINGLE_TABLES
from sphsim.scene.loader import parse_scene

pytestmark = pytest.mark.usefixtures("one_thread")

# ---------------------------------------------------------------------------
# TOML writing (any value, including nan, inf, nested tables, odd keys)


def _str(k: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    out = []
    for ch in k:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


_key = _str  # a quoted key accepts any text


def _val(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_val(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict) -> str:
    """TOML text of a document: top-level scalars first, then tables; a list of
    dicts is written as an array of tables, anything else inline."""
    top, tables = [], []
    for name, body in doc.items():
        if isinstance(body, dict):
            tables.append(f"[{_key(name)}]")
            tables += [f"{_key(k)} = {_val(v)}" for k, v in body.items()]
        elif isinstance(body, list) and body and all(isinstance(x, dict) for x in body):
            for item in body:
                tables.append(f"[[{_key(name)}]]")
                tables += [f"{_key(k)} = {_val(v)}" for k, v in item.items()]
        else:
            top.append(f"{_key(name)} = {_val(body)}")
    return "\n".join(top + tables) + "\n"


# ---------------------------------------------------------------------------
# strategies

KEYS = sorted({p.key for p in PARAMS})
TABLES = list(SINGLE_TABLES + ARRAY_TABLES)
CHOICES = sorted({str(c) for p in PARAMS if p.choices for c in p.choices})

text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=20)  # TOML text has no surrogates
# key names and values, line breaks and other control characters included (the message
# quotes such a name with escapes: test_a_key_with_a_line_break_gives_a_one_line_message)
plain_text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)
names = st.one_of(st.sampled_from(KEYS), st.sampled_from(TABLES), plain_text)
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, -1.0, 1e-300, 1e300, -1e300, 1e-9, 1e9,
                                    float("nan"), float("inf"), -float("inf")]))
ints = st.one_of(st.integers(-10, 10), st.integers(-2**63, 2**63 - 1),
                 st.sampled_from([0, -1, 2, 3, 4, 2**31, 2**40, 10**30]))
scalars = st.one_of(floats, ints, st.booleans(), text, st.sampled_from(CHOICES))
values = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(names, inner, max_size=3)),
    max_leaves=10)
vectors = st.lists(st.one_of(floats, ints), min_size=0, max_size=4)


def valid_tables(dim):
    """Valid scene tables to mutate (small scene, plus an emitter and an obstacle)."""
    t = small_scene(dim)
    if dim == 2:
        t["emitter"] = [{"position": [0.3, 0.25], "direction": [1.0, 0.0], "speed": 1.0,
                         "radius": 0.03, "max_particles": 50}]
        t["obstacle"] = [{"lo": [0.3, 0.0], "hi": [0.35, 0.05]}]
    else:
        t["emitter"] = [{"position": [0.25, 0.25, 0.15], "direction": [1.0, 0.0, 0.0],
                         "speed": 1.0, "radius": 0.03, "max_particles": 50}]
        t["obstacle"] = [{"lo": [0.2, 0.0, 0.0], "hi": [0.25, 0.05, 0.3]}]
    return t


FACTORS = [0.0, -1.0, 1e-300, 1e-30, 1e-9, 1e-3, 0.5, 0.999, 1.001, 2.0, 10.0, 1e3, 1e9,
           1e300, float("nan"), float("inf")]


def _tweak(v, draw):
    """A near-valid change: a number scaled (by 0, -1, tiny, huge, nan, inf...), one
    vector component scaled, a list shortened or lengthened, a bool flipped."""
    if isinstance(v, bool):
        return not v
    if isinstance(v, (int, float)):
        r = v * draw(st.sampled_from(FACTORS))
        return int(r) if isinstance(v, int) and math.isfinite(r) and abs(r) < 2**63 else r
    if isinstance(v, list) and v:
        v = list(v)
        what = draw(st.sampled_from(["one", "one", "short", "long"]))
        if what == "short":
            return v[:-1]
        if what == "long":
            return v + [v[-1]]
        k = draw(st.integers(0, len(v) - 1))
        v[k] = _tweak(v[k], draw) if isinstance(v[k], (int, float)) else draw(scalars)
        return v
    return draw(scalars)


@st.composite
def mutated_scenes(draw):
    """A valid scene with 1-4 random edits: a value replaced (by junk, a vector,
    or a boundary number), a key added or deleted, a table replaced or removed."""
    t = valid_tables(draw(st.sampled_from([2, 3])))
    for _ in range(draw(st.integers(1, 4))):
        table = draw(st.sampled_from(sorted(t) + TABLES))
        body = t.get(table)
        kind = draw(st.sampled_from(["tweak"] * 6 + ["set", "set", "vector", "add", "delete",
                                                     "table"]))
        if isinstance(body, list):
            body = body[0] if body else {}
        if kind == "table":
            t[table] = draw(st.one_of(values, st.just([]), st.just({})))
            continue
        if not isinstance(body, dict):
            body = t[table] = {}
        if kind == "tweak" and body:
            key = draw(st.sampled_from(sorted(body)))
            body[key] = _tweak(body[key], draw)
        elif kind == "delete" and body:
            body.pop(draw(st.sampled_from(sorted(body))))
        elif kind == "add":
            body[draw(names)] = draw(values)
        else:
            key = draw(st.sampled_from(sorted(body))) if body and kind != "add" else draw(names)
            body[key] = draw(vectors if kind == "vector" else values)
    return t


random_docs = st.dictionaries(names, st.one_of(values, st.dictionaries(names, values, max_size=5),
                                               st.lists(st.dictionaries(names, values, max_size=4),
                                                        min_size=1, max_size=2)),
                              max_size=6)


def loads_or_scene_error(text: str):
    """parse_scene(text) must return a Scene or raise SceneError, nothing else."""
    try:
        sc = parse_scene(text, "<fuzz>")
    except SceneError as e:
        msg = str(e)
        assert msg.startswith("<fuzz>") or msg.startswith("--set"), msg
        assert len(msg.strip().splitlines()) == 1, f"message is not one line: {msg!r}"
        return None
    # what loads is resolved and self-consistent
    lo, hi = sc["domain.lo"], sc["domain.hi"]
    assert all(math.isfinite(x) for x in lo + hi) and all(b > a for a, b in zip(lo, hi))
    assert sc["fluid.spacing"] > 0 and sc["fluid.h"] > sc["fluid.spacing"]  # (h = spacing: none)
    assert math.isfinite(sc["fluid.mass"]) and sc["fluid.mass"] > 0
    assert math.isfinite(sc["eos.sound_speed"]) and sc["eos.sound_speed"] > 0
    return sc


FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@FUZZ
@given(mutated_scenes())
def test_mutated_scenes_load_or_raise_scene_error(tables):
    loads_or_scene_error(dumps(tables))


@FUZZ
@given(random_docs)
def test_random_documents_load_or_raise_scene_error(doc):
    loads_or_scene_error(dumps(doc))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.text(max_size=200))
def test_random_text_loads_or_raises_scene_error(text):
    loads_or_scene_error(text)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.sampled_from(sorted(p.name for p in PARAMS if p.table in SINGLE_TABLES)),
       st.one_of(plain_text, st.sampled_from(["nan", "inf", "-inf", "-1", "1e400", "1e-300",
                                                         "[1, 2, 3]", "{a = 1}", "", "="])))
def test_overrides_load_or_raise_scene_error(name, value):
    text = toml_text(small_scene(2))
    try:
        parse_scene(text, "<fuzz>", [f"{name}={value}"])
    except SceneError as e:
        assert len(str(e).strip().splitlines()) == 1, str(e)


@pytest.mark.parametrize("name", ["a\nb", "x\ry", "\u2028"])
def test_a_key_with_a_line_break_gives_a_one_line_message(name):
    def scene_with(table, value):
        t = small_scene(2)
        if table is None:
            t[name] = value
        else:
            t[table][name] = value
        return dumps(t)

    texts = [scene_with("fluid", 1), scene_with(None, 0.0), scene_with(None, {})]
    shown = repr(name)[1:-1]  # the name as the message quotes it: escapes, not the break
    for text in texts:
        with pytest.raises(SceneError) as e:
            parse_scene(text, "<fuzz>")
        assert len(str(e.value).splitlines()) == 1, str(e.value)
        assert shown in str(e.value), str(e.value)
    # --set strips the spaces around a name (a line break counts), so put it inside one
    inner = f"k{name}k"
    for ov in (f"output.level={inner}", f"fluid.{inner}=1", f"{inner}.spacing=1"):
        with pytest.raises(SceneError) as e:
            parse_scene(toml_text(small_scene(2)), "<fuzz>", [ov])
        assert len(str(e.value).splitlines()) == 1, str(e.value)
        assert repr(inner)[1:-1] in str(e.value), str(e.value)


@pytest.mark.parametrize("key, value", [("spacing", 1e-60), ("spacing", 1e-300),
                                        ("spacing", 2e298), ("spacing", 1e10), ("h", 1e200)])
def test_a_tiny_or_huge_spacing_or_h_is_a_scene_error(key, value):
    # 2e298 was an OverflowError traceback (h^9 in the kernel constants) before the range
    # got its upper end; found by the mutated-scenes fuzz with ten times the examples
    t = small_scene(3)
    t["fluid"][key] = value
    if key == "h":
        del t["fluid"]["h_ratio"]  # (both given is an error of its own)
    with pytest.raises(SceneError) as e:
        parse_scene(toml_text(t), "<fuzz>")
    assert "out of range" in str(e.value) or "too large" in str(e.value), str(e.value)


def test_every_shipped_scene_loads_under_the_fuzz_checks():
    for p in sorted(CONFIGS.glob("*.toml")):
        assert loads_or_scene_error(p.read_text()) is not None, p


# ---------------------------------------------------------------------------
# the command line: exit 2, one line, nothing written

CLI_CASES = {
    "nan-spacing": ("fluid", "spacing", float("nan")),
    "inf-domain": ("domain", "hi", [float("inf"), 0.3]),
    "negative-duration": ("time", "duration", -1.0),
    "huge-int-dim": ("scene", "dim", 2**63 - 1),
    "nested-table-value": ("fluid", "spacing", {"a": {"b": [1, "x"]}}),
    "string-gravity": ("gravity", "g", "down"),
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_bad_scene_through_the_command_line(case, in_tmp, cli):
    table, key, value = CLI_CASES[case]
    t = small_scene(2)
    t.setdefault(table, {})[key] = value
    p = in_tmp / "bad.toml"
    p.write_text(dumps(t))
    for command in (["run", p, "--out", in_tmp / "o.h5", "--quiet"], ["check", p]):
        r = cli(*command)
        assert r.exit_code == 2, (command, r.output)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("sphsim: error: "), r.stderr
        assert "Traceback" not in r.output
    assert not (in_tmp / "o.h5").exists() and not (in_tmp / "o.h5.partial").exists()


@pytest.mark.parametrize("spacing", ["1e-6", "2e-4", "1e-5"])
def test_a_scene_too_large_for_the_machine_is_refused(spacing, in_tmp, cli):
    """Billions of particles: a clear exit-2 message before any allocation, no
    MemoryError traceback."""
    p = write_scene(in_tmp / "big.toml", small_scene(3))
    r = cli("run", p, "--out", in_tmp / "o.h5", "--quiet", "--set", f"fluid.spacing={spacing}")
    assert r.exit_code == 2, r.output
    assert "particles" in r.stderr and "Traceback" not in r.output
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (in_tmp / "o.h5").exists()


def test_cli_subprocess_bad_scene_prints_no_traceback(in_tmp):
    """The real program (not the in-process runner): status 2, one stderr line."""
    import subprocess

    from conftest import sphsim_command

    p = in_tmp / "bad.toml"
    p.write_text(dumps({**small_scene(2), "fluid": {"spacing": float("nan")}}))
    r = subprocess.run(sphsim_command() + ["run", str(p), "--out", "o.h5", "-q"], cwd=in_tmp,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not (in_tmp / "o.h5").exists()


# ---------------------------------------------------------------------------
# output paths


@pytest.fixture
def scene_file(in_tmp):
    return write_scene(in_tmp / "s.toml", small_scene(2))


def test_output_folder_missing(scene_file, in_tmp, cli):
    r = cli("run", scene_file, "--out", in_tmp / "nope" / "o.h5", "-q")
    assert r.exit_code == 2 and "does not exist" in r.stderr
    assert not (in_tmp / "nope").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write to a read-only folder")
def test_output_folder_not_writable(scene_file, in_tmp, cli):
    ro = in_tmp / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        r = cli("run", scene_file, "--out", ro / "o.h5", "-q")
        assert r.exit_code == 2 and "not writable" in r.stderr
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o700)


def test_output_folder_not_writable_as_root_too(scene_file, in_tmp, cli, monkeypatch):
    """The same check without relying on permissions (root may write anywhere):
    os.access says no."""
    import sphsim.io.writer as out

    real = os.access
    target = str(in_tmp / "ro")
    (in_tmp / "ro").mkdir()
    monkeypatch.setattr(out.os, "access",
                        lambda p, mode: False if str(p) == target else real(p, mode))
    r = cli("run", scene_file, "--out", in_tmp / "ro" / "o.h5", "-q")
    assert r.exit_code == 2 and "not writable" in r.stderr
    assert list((in_tmp / "ro").iterdir()) == []


def test_output_is_a_folder(scene_file, in_tmp, cli):
    (in_tmp / "d.h5").mkdir()
    r = cli("run", scene_file, "--out", in_tmp / "d.h5", "-q")
    assert r.exit_code == 2 and "is a folder" in r.stderr


def test_existing_output_is_kept_unless_overwrite(scene_file, in_tmp, cli):
    target = in_tmp / "o.h5"
    target.write_bytes(b"precious")
    r = cli("run", scene_file, "--out", target, "-q")
    assert r.exit_code == 2 and "--overwrite" in r.stderr
    assert target.read_bytes() == b"precious"
    r = cli("run", scene_file, "--out", target, "-q", "--overwrite")
    assert r.exit_code == 0, r.output
    assert status_of(target)["state"] == "complete"


def test_a_write_that_fails_mid_run_exits_4_and_keeps_the_frames(scene_file, in_tmp, cli,
                                                                 monkeypatch):
    """The 4th frame's particle write raises OSError (as a full disk does): exit
    status 4, one message, and the frames before it are intact and readable."""
    real = h5py.Dataset.__setitem__
    calls = {"n": 0}

    def flaky(self, key, value):
        if self.name == "/particles/position":
            calls["n"] += 1
            if calls["n"] == 4:
                raise OSError(28, "No space left on device")
        return real(self, key, value)

    monkeypatch.setattr(h5py.Dataset, "__setitem__", flaky)
    out = in_tmp / "o.h5"
    r = cli("run", scene_file, "--out", out, "-q")
    monkeypatch.setattr(h5py.Dataset, "__setitem__", real)
    assert r.exit_code == 4, r.output
    assert "No space left" in r.stderr and "Traceback" not in r.output
    assert len(r.stderr.strip().splitlines()) == 1
    frames = read_frames(out)
    assert len(frames) == 3
    for f in frames:
        assert np.all(np.isfinite(f["position"]))
    assert [f["time"] for f in frames] == pytest.approx([0.0, 0.005, 0.01])


def test_a_flush_that_fails_mid_run_exits_4(scene_file, in_tmp, cli, monkeypatch):
    """What a full disk does inside h5py: Dataset.flush raises RuntimeError (found by
    this test; output.py now reports it as an output error, exit 4)."""
    real = h5py.Dataset.flush
    calls = {"n": 0}

    def flaky(self):
        if self.name == "/particles/position":
            calls["n"] += 1
            if calls["n"] == 4:
                raise RuntimeError("Unable to flush dataset (file write failed: No space left "
                                   "on device)")
        return real(self)

    monkeypatch.setattr(h5py.Dataset, "flush", flaky)
    out = in_tmp / "o.h5"
    r = cli("run", scene_file, "--out", out, "-q")
    monkeypatch.setattr(h5py.Dataset, "flush", real)
    assert r.exit_code == 4, r.output
    assert len(read_frames(out)) >= 3


def test_a_write_failure_on_a_tiny_tmpfs(scene_file, in_tmp):
    """A real full disk: a 1 MB tmpfs (root on Linux), the real program in a child
    process (a crash must not take the test run with it)."""
    import subprocess

    from conftest import sphsim_command

    mnt = in_tmp / "tiny"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
                        capture_output=True).returncode == 0
    if not ok:
        pytest.skip("cannot mount a tmpfs here")
    try:
        out = mnt / "o.h5"
        r = subprocess.run(sphsim_command() + [
            "run", str(scene_file), "--out", str(out), "-q", "--set", "time.duration=2.0",
            "--set", "output.interval=0.001", "--set", "output.compression='none'"],
            capture_output=True, text=True, timeout=300)
        assert "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.returncode == 4, (r.returncode, r.stderr)
        assert len(read_frames(out)) >= 1  # what was written stays readable
        from conftest import status_of

        assert status_of(out)["state"] == "error"  # not left "running"
        # (the sidecar is rewritten only where there is room: test_ownership checks it)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


# ---------------------------------------------------------------------------
# --resume with a damaged file


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """A complete small run to damage."""
    from click.testing import CliRunner

    from sphsim.cli import cli as group

    d = tmp_path_factory.mktemp("resume")
    s = write_scene(d / "s.toml", small_scene(2))
    r = CliRunner().invoke(group, ["run", str(s), "--out", str(d / "good.h5"), "-q",
                                   "--set", "time.duration=0.01"])
    assert r.exit_code == 0, r.output
    return s, d / "good.h5"


def _damage(kind: str, src: Path, dst: Path) -> None:
    data = src.read_bytes()
    if kind == "truncated-half":
        dst.write_bytes(data[: len(data) // 2])
    elif kind == "truncated-header":
        dst.write_bytes(data[:100])
    elif kind == "empty":
        dst.write_bytes(b"")
    elif kind == "garbage":
        dst.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == "zeroed-middle":
        b = bytearray(data)
        mid = len(b) // 2
        b[mid: mid + 4096] = bytes(min(4096, len(b) - mid))
        dst.write_bytes(bytes(b))
    elif kind == "not-sphsim":
        with h5py.File(dst, "w") as f:
            f["x"] = np.arange(3)
    elif kind == "no-checkpoint":
        shutil.copy(src, dst)
        with h5py.File(dst, "r+") as f:
            del f["checkpoint"]
    elif kind == "text":
        dst.write_text("this is not an HDF5 file\n")
    else:
        raise AssertionError(kind)


DAMAGE = ["truncated-half", "truncated-header", "empty", "garbage", "zeroed-middle",
          "not-sphsim", "no-checkpoint", "text"]


@pytest.mark.parametrize("kind", DAMAGE)
def test_resume_from_a_damaged_file_is_refused_and_leaves_it_as_it_was(kind, good_run, in_tmp,
                                                                       cli):
    scene, good = good_run
    bad = in_tmp / f"{kind}.h5"
    _damage(kind, good, bad)
    before = bad.read_bytes()
    r = cli("run", scene, "--resume", bad, "-q", "--set", "time.duration=0.02")
    if kind == "zeroed-middle" and r.exit_code == 0:
        # the zeroed bytes fell where resuming reads nothing: then it must have continued
        # exactly as from the intact file, frame for frame (never a silent corruption)
        clean = in_tmp / "clean.h5"
        shutil.copy(good, clean)
        assert cli("run", scene, "--resume", clean, "-q", "--set",
                   "time.duration=0.02").exit_code == 0
        assert_same_frames(read_frames(bad), read_frames(clean))
        return
    assert r.exit_code == 2, (kind, r.output)
    msg = r.stderr.strip()
    assert len(msg.splitlines()) == 1 and msg.startswith("sphsim: error: "), msg
    assert bad.name in msg, msg
    assert "Traceback" not in r.output
    assert bad.read_bytes() == before, "the damaged file was changed"


def test_resume_of_a_missing_file(good_run, in_tmp, cli):
    scene, _ = good_run
    r = cli("run", scene, "--resume", in_tmp / "missing.h5", "-q")
    assert r.exit_code == 2 and "missing.h5" in r.stderr
    assert not (in_tmp / "missing.h5").exists()
