"""Every `sphsim render` and `sphsim export` command line in README.md and docs/ is a valid
command: its options parse, and its frame selection selects frames of the README's own
run (the dam break: 3 s every 0.04 s, 76 frames). (Running them all would render minutes
of movies; the commands' behaviour is tested in tests/viz and tests/io.)"""

from __future__ import annotations

import re
import shlex

import pytest

from conftest import ROOT

README_RUN_FRAMES = 76


def command_lines(name):
    lines = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for block in re.findall(r"```sh\n(.*?)```", doc.read_text(), re.S):
            for line in block.splitlines():
                line = line.split("#")[0].strip()
                if line.startswith("time "):
                    line = line[5:]
                for part in line.split("&&"):
                    part = part.strip()
                    if part.startswith(f"sphsim {name} "):
                        lines.append((doc.name, part))
    return lines


def test_the_docs_have_such_commands():
    assert len(command_lines("render")) >= 5 and len(command_lines("export")) >= 2


@pytest.mark.parametrize("doc, line", command_lines("render") + command_lines("export"))
def test_a_documented_command_parses_and_selects_frames(doc, line):
    from sphsim.io.reader import parse_frames

    name, args = shlex.split(line)[1], shlex.split(line)[2:]
    if name == "render":
        from sphsim.viz.render import render_command as command
    else:
        from sphsim.viz.export import export_command as command
    ctx = command.make_context(f"sphsim {name}", args)  # raises on a bad option
    frames = parse_frames(ctx.params.get("frames"), README_RUN_FRAMES)
    assert frames and max(frames) < README_RUN_FRAMES
