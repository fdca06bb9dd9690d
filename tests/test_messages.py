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
