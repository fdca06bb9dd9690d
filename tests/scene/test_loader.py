"""Scene loading: resolved defaults, overrides, and one clear message for every bad scene.

A bad scene must raise SceneError (exit status 2) with one line that names the
file, the table and the key at fault and says how to fix it; through the command
line it must print that line (no traceback) and write nothing.
"""

from __future__ import annotations

import json
import math

import pytest

from conftest import small_scene, toml_text, write_scene
from sphsim.errors import InputError, SceneError
from sphsim.physics.kernels import lattice_sum
from sphsim.scene.loader import builtin_scene_text, load_scene, parse_scene


def edit(**changes):
    """small 2D scene tables with changes {"table.key": value} (value None deletes the key,
    a value for "table" replaces the whole table)."""
    t = small_scene(2)
    for name, value in changes.items():
        table, _, key = name.partition(".")
        if not key:
            if value is None:
                t.pop(table, None)
            else:
                t[table] = value
            continue
        body = t.setdefault(table, {})
        if isinstance(body, list):  # "block.jitter": the first entry
            body = body[0]
        if value is None:
            body.pop(key, None)
        else:
            body[key] = value
    return toml_text(t)


OUTSIDE = {"lo": [0.3, 0.0], "hi": [0.5, 0.1]}
OBSTACLE = [{"lo": [0.1, 0.1], "hi": [0.15, 0.3]}]
EMITTER = {"position": [0.3, 0.2], "direction": [1.0, 0.0], "speed": 1.0, "radius": 0.03}

# id: (scene text, overrides, [substrings the message must contain: where and how to fix])
BAD = {
    "syntax-unclosed-table": ("[fluid\nspacing = 0.02\n", [],
                              ["TOML syntax error", "line 1", "Fix the syntax"]),
    "syntax-bare-string": (edit() + '\n[kernel]\ndensity = poly6\n', [],
                           ["TOML syntax error", "strings need quotes"]),
    "unknown-key": (edit(**{"fluid.spacng": 0.02}), [],
                    ["[fluid] spacng", "unknown key", "did you mean 'spacing'?"]),
    "unknown-key-far": (edit(**{"fluid.zzz": 1}), [],
                        ["[fluid] zzz", "unknown key", "valid keys: rest_density, spacing"]),
    "unknown-key-in-block": (edit(**{"block.velocty": [1.0, 0.0]}), [],
                             ["[[block]] #0 velocty", "did you mean 'velocity'?"]),
    "unknown-table": (edit(fluids={"spacing": 0.02}), [],
                      ["[fluids]", "unknown table", "did you mean [fluid]?"]),
    "key-outside-tables": ("dim = 2\n" + edit(), [],
                           ["dim", "outside any table", "[scene]"]),
    "wrong-type-number": (edit(**{"fluid.spacing": "0.02"}), [],
                          ["[fluid] spacing", "expected a number", "string"]),
    "wrong-type-bool": (edit(**{"eos.clamp_negative": 1}), [],
                        ["[eos] clamp_negative", "expected true or false"]),
    "wrong-type-vector-length": (edit(**{"domain.hi": [0.4]}), [],
                                 ["[domain] hi", "expected a list of 2 numbers", "scene.dim = 2"]),
    "wrong-type-vector-entry": (edit(**{"gravity.g": [0.0, "down"]}), [],
                                ["[gravity] g", "expected numbers", "'down'"]),
    "wrong-type-int": (edit(**{"output.level": 4.5}), [],
                       ["[output] level", "expected a whole number"]),
    "wrong-type-table": ("fluid = 3\n" + edit(fluid=None), [],
                         ["fluid", "expected a table"]),
    "array-table-written-once": (edit(block=None) + "[block]\nlo = [0.0, 0.0]\nhi = [0.2, 0.2]\n", [],
                                 ["[block]", "must be written [[block]]"]),
    "single-table-repeated": (edit(fluid=None) + "[[fluid]]\nspacing = 0.02\n", [],
                              ["[[fluid]]", "must be written [fluid]"]),
    "bad-choice": (edit(**{"eos.model": "tiat"}), [],
                   ["[eos] model", "'tiat' is not allowed", "linear | tait", "did you mean 'tait'?"]),
    "bad-dim": (edit(**{"scene.dim": 4}), [], ["[scene] dim", "choose one of 2 | 3"]),
    "bad-field": (edit(**{"output.fields": ["position", "vel"]}), [],
                  ["[output] fields", "'vel' is not a field", "position | velocity"]),
    "negative-spacing": (edit(**{"fluid.spacing": -0.02}), [],
                         ["[fluid] spacing", "out of range", "give a value of at least 1e-06"]),
    "zero-duration": (edit(**{"time.duration": 0.0}), [],
                      ["[time] duration", "out of range", "above 0"]),
    "cfl-too-big": (edit(**{"time.cfl": 1.5}), [], ["[time] cfl", "at most 1"]),
    "jitter-too-big": (edit(**{"block.jitter": 0.7}), [],
                       ["[[block]] #0 jitter", "at most 0.5"]),
    "not-finite": ("[fluid]\nspacing = nan\n" + edit(fluid=None), [],
                   ["[fluid] spacing", "must be finite"]),
    "h-ratio-below-one": (edit(**{"fluid.h_ratio": 0.8}), [],
                          ["[fluid] h_ratio", "out of range", "above 1"]),
    "h-below-spacing": (edit(**{"fluid.h": 0.01, "fluid.h_ratio": None}), [],
                        ["[fluid] h", "below the spacing", "Use h > spacing"]),
    # h = spacing: no lattice neighbour within h (the kernels vanish at r = h); with Morris
    # viscosity this was a ZeroDivisionError traceback (its lattice factor is 0), found by
    # running random valid scenes
    "h-ratio-one": (edit(**{"fluid.h_ratio": 1.0}), [],
                    ["[fluid] h_ratio", "out of range", "above 1"]),
    "h-equal-to-spacing": (edit(**{"fluid.h": 0.02, "fluid.h_ratio": None}), [],
                           ["[fluid] h", "equal to the spacing", "Use h > spacing"]),
    "missing-required": (edit(**{"domain.hi": None}), [],
                         ["[domain] hi", "missing", "add `hi = ...`"]),
    "missing-duration": (edit(**{"time.duration": None}), [],
                         ["[time] duration", "missing", "add `duration = ...`"]),
    "domain-inverted": (edit(**{"domain.lo": [0.5, 0.0]}), [],
                        ["[domain] hi", "must be above lo"]),
    "periodic-too-short": (edit(**{"domain.periodic": [True, False], "domain.hi": [0.1, 0.3],
                                   "block.hi": [0.1, 0.2]}), [],
                           ["[domain] periodic", "at least 3 h"]),
    "block-outside-domain": (edit(block=[OUTSIDE]), [],
                             ["[[block]] #0", "outside the domain on axis 0", "move or shrink it"]),
    "block-thinner-than-spacing": (edit(block=[{"lo": [0.0, 0.0], "hi": [0.01, 0.2]}]), [],
                                   ["[[block]] #0", "thinner than the spacing", "at least one spacing thick"]),
    "block-inverted": (edit(block=[{"lo": [0.2, 0.0], "hi": [0.1, 0.2]}]), [],
                       ["[[block]] #0 hi", "must be above lo"]),
    "block-in-obstacle": (edit(obstacle=OBSTACLE), [],
                          ["[[block]] #0", "overlaps obstacle #0", "move or split the block"]),
    "obstacle-outside-domain": (edit(obstacle=[{"lo": [0.5, 0.0], "hi": [0.6, 0.1]}]), [],
                                ["[[obstacle]] #0", "outside the domain", "move it inside"]),
    "emitter-outside-domain": (edit(emitter=[dict(EMITTER, position=[0.39, 0.2])]), [],
                               ["[[emitter]] #0", "not inside the domain", "move it inside"]),
    "emitter-in-obstacle": (edit(block=[{"lo": [0.0, 0.0], "hi": [0.08, 0.2]}], obstacle=OBSTACLE,
                                 emitter=[dict(EMITTER, position=[0.12, 0.2])]), [],
                            ["[[emitter]] #0", "inside obstacle #0", "move it out"]),
    "emitter-zero-direction": (edit(emitter=[dict(EMITTER, direction=[0.0, 0.0])]), [],
                               ["[[emitter]] #0 direction", "must not be the zero vector", "e.g. [1.0, 0.0]"]),
    "emitter-radius-too-small": (edit(emitter=[dict(EMITTER, radius=0.005)]), [],
                                 ["[[emitter]] #0 radius", "below half the spacing", "radius >= spacing / 2"]),
    "emitter-missing-speed": (edit(emitter=[{k: v for k, v in EMITTER.items() if k != "speed"}]), [],
                              ["[[emitter]] #0 speed", "missing", "add `speed = ...`"]),
    "no-particles": (edit(block=None), [], ["no particles", "add a [[block]]", "[[emitter]]"]),
    "no-particles-emitter-too-late": (edit(block=None, emitter=[dict(EMITTER, start=1.0)]), [],
                                      ["[[emitter]]", "no particles", "start"]),
    "no-particles-emitter-capped": (edit(block=None, emitter=[dict(EMITTER, max_particles=1)]), [],
                                    ["[[emitter]]", "no particles", "max_particles"]),
    "tait-with-k": (edit(**{"eos.k": 100.0}), [], ["[eos] k", "only with model = 'linear'"]),
    "epsilon-without-mueller": (edit(**{"viscosity.epsilon": 1.0}), [],
                                ["[viscosity] epsilon", "only with model = 'mueller'", "remove epsilon"]),
    "nu-without-morris": (edit(**{"viscosity.model": "none"}), [],
                          ["[viscosity] nu", "only with model = 'morris'", "remove nu"]),
    "dt-min-above-max": (edit(**{"time.dt_min": 0.1}), [], ["[time] dt_min", "0.1 s must not exceed dt_max = 0.01 s", "lower dt_min"]),
    "no-sound-speed-default": (edit(**{"eos.sound_speed": None, "gravity.g": [0.0, 0.0]}), [],
                               ["[eos] sound_speed", "Give eos.sound_speed"]),
    # overrides
    "set-unknown-parameter": (edit(), ["fluid.spacng=0.01"],
                              ["[fluid] spacng", "did you mean 'spacing'?", "--set fluid.spacng=0.01"]),
    "set-unknown-table": (edit(), ["fluids.spacing=0.01"],
                          ["--set fluids.spacing", "unknown parameter", "did you mean fluid.spacing?"]),
    "set-bad-value": (edit(), ["fluid.spacing=abc"],
                      ["[fluid] spacing", "expected a number", "--set fluid.spacing=abc"]),
    "set-without-value": (edit(), ["fluid.spacing"], ["--set 'fluid.spacing'", "expected table.key=value"]),
    "set-bad-index": (edit(), ["block.3.lo=[0,0]"],
                      ["--set block.3.lo", "1 [[block]] entries", "index 0..0"]),
    "set-index-of-single-block": (edit(block=None) + "[block]\nlo = [0.0, 0.0]\nhi = [0.2, 0.2]\n",
                                  ["block.0.lo=[0,0]"], ["--set block.0.lo", "must be written [[block]]"]),
    "set-h-below-spacing": (edit(), ["fluid.h=0.001"], ["[fluid] h", "below the spacing", "--set fluid.h=0.001"]),
    # a fixed h with a much finer spacing: once a lattice sum over millions of points that
    # hung (h/spacing = 400 took over a minute); now refused before any work
    "set-spacing-far-below-h": (edit(**{"fluid.h": 0.4, "fluid.h_ratio": None}), ["fluid.spacing=0.001"],
                                ["[fluid] h", "400 x the spacing", "more than 6 x",
                                 "--set fluid.spacing=0.001"]),
    # numbers whose squares and products overflowed (OverflowError, ZeroDivisionError, inf
    # energies and RuntimeWarnings)
    "huge-duration": (edit(), ["time.duration=1e308"], ["[time] duration", "too large", "1e+12"]),
    "huge-sound-speed": (edit(), ["eos.sound_speed=1e200"], ["[eos] sound_speed", "too large"]),
    "huge-max-speed": (edit(), ["watch.max_speed=1e200"], ["[watch] max_speed", "too large"]),
    "huge-max-density": (edit(), ["watch.max_density_ratio=1e308"], ["[watch] max_density_ratio",
                                                                      "too large"]),
    "huge-domain": (edit(), ["domain.lo=[-1e308,-1e308]"], ["[domain] lo", "too large"]),
    "huge-k": (edit(eos={"model": "linear", "k": 1e308}), [], ["[eos] k", "too large"]),
    "huge-emitter-speed": (edit(emitter=[dict(EMITTER, speed=1e308)]), [],
                           ["[[emitter]] #0 speed", "too large"]),
    "nul-in-output-path": (edit(**{"output.path": "a\u0000b.h5"}), [],
                           ["[output] path", "'a\\x00b.h5' is not a usable file name"]),
    "set-with-a-line-break": (edit(), ["fluid.spacing=0.02\n[fluid]\nmass=1"],
                              ["--set 'fluid.spacing=0.02\\n[fluid]", "line break"]),
    "h-and-h-ratio": (edit(**{"fluid.h": 0.05}), [], ["[fluid]", "either h", "h_ratio", "not both"]),
    "blocks-identical": (edit(block=[{"lo": [0.0, 0.0], "hi": [0.2, 0.2]}] * 2), [],
                         ["[[block]] #1", "overlaps [[block]] #0", "touch at most"]),
    "blocks-overlapping": (edit(block=[{"lo": [0.0, 0.0], "hi": [0.2, 0.2]},
                                       {"lo": [0.1, 0.1], "hi": [0.3, 0.2]}]), [],
                           ["[[block]] #1", "overlaps [[block]] #0"]),
    "nozzle-inside-a-block": (edit(emitter=[dict(EMITTER, position=[0.1, 0.1])]), [],
                              ["[[emitter]] #0", "inside [[block]] #0"]),
}


FLAG_ERRORS = {"set-unknown-table", "set-without-value", "set-bad-index", "set-index-of-single-block",
               "set-with-a-line-break"}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scene_gives_one_clear_message(case):
    text, overrides, expected = BAD[case]
    with pytest.raises(SceneError) as info:
        parse_scene(text, "bad.toml", overrides)
    err = info.value
    assert err.exit_code == 2 and isinstance(err, InputError)
    msg = str(err)
    assert "\n" not in msg  # one line
    # names where the mistake is: the file, or the --set flag when the flag itself is bad
    assert msg.startswith("--set " if case in FLAG_ERRORS else "bad.toml: "), msg
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scene_on_the_command_line_exits_2_and_writes_nothing(case, in_tmp, cli):
    text, overrides, expected = BAD[case]
    (in_tmp / "bad.toml").write_text(text)
    args = ["run", "bad.toml", "--quiet"]
    for ov in overrides:
        args += ["--set", ov]
    res = cli(*args)
    assert res.exit_code == 2, res.output
    assert isinstance(res.exception, SystemExit)  # handled, not a crash
    assert "Traceback" not in res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("sphsim: error: "), res.stderr
    assert expected[0] in lines[0]
    assert res.stdout == ""
    assert sorted(p.name for p in in_tmp.iterdir()) == ["bad.toml"]  # nothing written


@pytest.mark.parametrize("command", ["run", "check"])
def test_missing_folder_and_unreadable_scene_files(command, in_tmp, cli):
    (in_tmp / "folder.toml").mkdir()
    (in_tmp / "latin1.toml").write_bytes(b"[scene]\nname = \"caf\xe9\"\n")
    for name, part in (("missing.toml", "no such scene file"), ("folder.toml", "is a folder"),
                       ("latin1.toml", "cannot be read")):
        res = cli(command, name)
        assert res.exit_code == 2, res.output
        assert res.stderr.startswith(f"sphsim: error: {name}: ") and part in res.stderr
        assert "Traceback" not in res.output
    with pytest.raises(SceneError, match="no such scene file"):
        load_scene(in_tmp / "missing.toml")


def test_a_scene_that_is_a_device_a_fifo_or_huge_is_refused_without_reading(in_tmp, cli):
    import os

    os.mkfifo(in_tmp / "fifo.toml")  # an open would block until someone writes
    (in_tmp / "big.toml").write_bytes(b"# " + b"x" * (1 << 20) + b"\n")
    for name, part in (("/dev/zero", "is not a regular file"), ("fifo.toml", "is not a regular file"),
                       ("big.toml", "a scene file is at most 1,048,576 bytes")):
        res = cli("run", name, "-q")
        assert res.exit_code == 2 and part in res.stderr, res.output
        assert len(res.stderr.strip().splitlines()) == 1


def test_two_blocks_that_share_a_face_are_fine():
    sc = parse_scene(edit(block=[{"lo": [0.0, 0.0], "hi": [0.2, 0.1]},
                                 {"lo": [0.0, 0.1], "hi": [0.2, 0.2]}]), "ok.toml")
    assert len(sc.blocks) == 2


# -- good scenes --------------------------------------------------------------------------------


def test_defaults_are_resolved():
    sc = parse_scene(edit(**{"domain.lo": None, "fluid.rest_density": None}), "s.toml")
    s = 0.02
    assert sc["domain.lo"] == [0.0, 0.0]
    assert sc["domain.periodic"] == [False, False]
    assert sc["gravity.g"] == [0.0, -9.81]
    assert sc["fluid.h"] == pytest.approx(2.5 * s)
    assert sc["fluid.h_ratio"] == pytest.approx(2.5)
    assert sc["fluid.particle_radius"] == pytest.approx(s / 2)
    assert sc["fluid.rest_density"] == 1000.0
    # the mass that gives the resting lattice exactly the rest density
    assert sc["fluid.mass"] * lattice_sum(2, s, 2.5 * s, sc["kernel.density"]) == pytest.approx(
        1000.0, rel=1e-14)
    # and that mass is within about 1% of rest_density * spacing^dim (docs of fluid.mass)
    assert sc["fluid.mass"] == pytest.approx(1000.0 * s**2, rel=0.015)
    assert sc.blocks[0]["velocity"] == [0.0, 0.0]
    assert sc["output.fields"] == ["position", "velocity", "density", "pressure", "id"]
    assert sc["time.dt"] == 0.0 and sc["eos.gamma"] == 7.0
    json.dumps(sc.resolved())  # plain data, stored in the output


def test_3d_gravity_default_is_down_y():
    t = small_scene(3)
    assert parse_scene(toml_text(t), "s.toml")["gravity.g"] == [0.0, -9.81, 0.0]


def test_rest_density_from_a_given_mass():
    sc = parse_scene(edit(**{"fluid.rest_density": None, "fluid.mass": 0.5}), "s.toml")
    assert sc["fluid.rest_density"] == pytest.approx(
        0.5 * lattice_sum(2, 0.02, 0.05, sc["kernel.density"]), rel=1e-14)


def test_sound_speed_default_is_ten_times_the_collapse_speed():
    sc = parse_scene(edit(**{"eos.sound_speed": None}), "s.toml")
    height = 0.2  # block top above the floor y = 0
    assert sc["eos.sound_speed"] == pytest.approx(10 * math.sqrt(2 * 9.81 * height), rel=1e-14)
    # a moving block faster than that sets the reference instead
    sc = parse_scene(edit(**{"eos.sound_speed": None, "block.velocity": [5.0, 0.0]}), "s.toml")
    assert sc["eos.sound_speed"] == pytest.approx(50.0)


def test_linear_eos_k_and_sound_speed_agree():
    base = {"eos.model": "linear", "eos.sound_speed": None, "eos.clamp_negative": None}
    sc = parse_scene(edit(**base, **{"eos.k": 400.0}), "s.toml")
    assert sc["eos.sound_speed"] == pytest.approx(20.0)
    sc = parse_scene(edit(**{"eos.model": "linear"}), "s.toml")  # sound_speed 20 given
    assert sc["eos.k"] == pytest.approx(400.0)
    with pytest.raises(SceneError, match="either k or sound_speed"):
        parse_scene(edit(**{"eos.model": "linear", "eos.k": 400.0}), "s.toml")


def test_overrides_of_every_kind():
    sc = parse_scene(edit(), "s.toml", [
        "fluid.spacing=0.01",                 # float
        "output.level=9",                     # int
        "eos.clamp_negative=false",           # bool
        "output.path=run 1/out.h5",           # bare string
        'scene.name="quoted name"',           # TOML string
        "block.0.lo=[0.05, 0]",               # repeated table, vector
        "output.fields=[\"density\"]",        # list of strings (position is always added)
        "watch.max_speed=4",                  # int given for a float
    ])
    assert sc["fluid.spacing"] == 0.01 and sc["fluid.h"] == pytest.approx(0.025)
    assert sc["output.level"] == 9
    assert sc["eos.clamp_negative"] is False
    assert sc["output.path"] == "run 1/out.h5"
    assert sc["scene.name"] == "quoted name"
    assert sc.blocks[0]["lo"] == [0.05, 0.0]
    assert sc["output.fields"] == ["position", "density"]
    assert sc["watch.max_speed"] == 4.0
    assert len(sc.overrides) == 8
    # with_overrides stacks on the original text and the earlier overrides
    sc2 = sc.with_overrides(["fluid.spacing=0.02"])
    assert sc2["fluid.spacing"] == 0.02 and sc2["output.level"] == 9
    assert sc2.text == sc.text


def test_builtin_scene_is_the_dam_break():
    sc = load_scene(None)
    assert sc.source == "<builtin dambreak.toml>"
    assert sc.text == builtin_scene_text()
    assert sc["scene.dim"] == 3 and sc["output.path"] == "dambreak.h5"
    assert sc.blocks[0]["hi"] == [4.0, 5.0, 4.0]
    # 10,000 particles at rest density: mass x lattice sum
    assert sc["fluid.rest_density"] == pytest.approx(
        1.0 * lattice_sum(3, 0.2, 0.4, sc["kernel.density"]), rel=1e-14)


def test_scene_files_load_with_their_path_as_source(tmp_path):
    p = write_scene(tmp_path / "ok.toml", small_scene(2))
    sc = load_scene(p, ["time.duration=0.5"])
    assert sc.source == str(p) and sc["time.duration"] == 0.5
    # the error message names the file as given
    (tmp_path / "bad.toml").write_text(edit(**{"fluid.spacng": 1}))
    with pytest.raises(SceneError, match=f"^{tmp_path / 'bad.toml'}: "):
        load_scene(tmp_path / "bad.toml")


def test_a_scene_saved_with_a_byte_order_mark_loads_as_without(tmp_path):
    # Windows editors may start a UTF-8 file with a BOM; tomllib calls it a syntax error
    plain = write_scene(tmp_path / "plain.toml", small_scene(2))
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    a, b = load_scene(plain), load_scene(bom)
    assert b.text == a.text and b.resolved() == a.resolved()
