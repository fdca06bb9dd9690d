"""What reaches the terminal: one line and exit 2 where there were tracebacks (memory),
no RuntimeWarnings from extreme but allowed numbers, and names from a scene printed and
stored safely (terminal escapes, XML)."""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET

import pytest

from conftest import small_scene, write_scene

pytestmark = pytest.mark.usefixtures("one_thread")


def one_line(res, code, words):
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], res.stderr


def test_the_size_check_uses_the_memory_available_now(in_tmp, cli, monkeypatch):
    import sphsim.solver.simulation as simulation

    write_scene("s.toml", small_scene(2))
    monkeypatch.setattr(simulation, "available_memory", lambda: 10_000)
    one_line(cli("run", "s.toml", "-q"), 2, "GiB of memory available now")
    monkeypatch.undo()
    assert simulation.available_memory() > 10_000


def test_a_memory_error_is_one_line(in_tmp, cli, monkeypatch):
    import sphsim.solver.simulation as simulation

    def no_memory(*a, **k):
        raise MemoryError()

    write_scene("s.toml", small_scene(2))
    monkeypatch.setattr(simulation.Simulation, "__init__", no_memory)
    one_line(cli("run", "s.toml", "-q"), 2, "out of memory")
    assert sorted(p.name for p in in_tmp.iterdir()) == ["s.toml"]


@pytest.mark.parametrize("override", ["watch.max_density_ratio=1e12", "domain.lo=[-1e12,-1e12]",
                                      "watch.max_speed=1e12"])
def test_the_largest_numbers_allowed_run_without_warnings(override, in_tmp, cli):
    write_scene("s.toml", small_scene(2))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = cli("run", "s.toml", "-q", "--max-steps", "12", "--set", override)
    assert res.exit_code == 0, (res.output, res.exception)


def test_a_scene_name_with_escapes_and_markup_is_shown_and_stored_safely(in_tmp, cli):
    t = small_scene(2)
    name = 'red \x1b[31m" < & >\x07'
    t["scene"]["name"] = name
    write_scene("s.toml", t)
    res = cli("run", "s.toml", "--max-steps", "1")
    assert res.exit_code == 0, res.output
    assert "\x1b" not in res.stderr and "\x07" not in res.stderr
    assert repr(name) in res.stderr
    root = ET.parse(in_tmp / "small.xmf").getroot()  # valid XML
    assert root.find(".//Information").get("Value") == 'red \\x1b[31m" < & >\\x07'


def test_progress_to_a_log_is_plain_lines(in_tmp, cli, monkeypatch):
    import sphsim.cli

    write_scene("s.toml", small_scene(2))
    monkeypatch.setattr(sphsim.cli, "PROGRESS_EVERY", 0.0)  # a line at every step
    res = cli("run", "s.toml", "--max-steps", "5")  # (the runner's stderr is not a terminal)
    assert res.exit_code == 0, res.output
    assert "\r" not in res.stderr
    lines = [line for line in res.stderr.splitlines() if line.startswith("progress   ")]
    assert len(lines) == 5 and "step 5, 100 particles" in lines[-1]
    assert "t = " in lines[0] and " of 0.02 s (" in lines[0]


def test_export_progress_to_a_log_is_plain_lines(tmp_path, cli, monkeypatch):
    import sphsim.console

    try:
        from . import _synth
    except ImportError:
        import _synth
    monkeypatch.setattr(sphsim.console, "LINE_EVERY", 0.0)
    res = cli("export", _synth.block_2d(tmp_path / "b.h5", n_frames=3))
    assert res.exit_code == 0, res.output
    assert "\r" not in res.stderr and "export: 2 of 3 frames" in res.stderr


def test_the_python_api_is_listed_documented_and_builds_a_scene_from_a_dict(in_tmp):
    import sphsim

    for name in ("load_scene", "parse_scene", "scene_from_dict", "Simulation", "run", "open_run",
                 "Run", "SceneError"):
        assert name in dir(sphsim) and name in sphsim.__all__
        obj = getattr(sphsim, name)
        assert obj.__doc__ and len(obj.__doc__) > 40, name
    assert sphsim.Simulation.field.__doc__
    from pathlib import Path

    assert (Path(sphsim.__file__).parent / "py.typed").is_file()
    tables = small_scene(2)
    sc = sphsim.scene_from_dict(tables, ["time.duration=0.01"])
    from conftest import toml_text

    assert sc.resolved() == sphsim.parse_scene(toml_text(tables), "x", ["time.duration=0.01"]).resolved()
    assert sphsim.parse_scene(sc.text).resolved()["fluid.spacing"] == 0.02  # its text loads back
    with pytest.raises(sphsim.SceneError, match="cannot be a scene value"):
        sphsim.scene_from_dict({"fluid": {"spacing": object()}})
