"""The parameter table (sphsim/scene/params.py), its generated reference page, and the
shipped scenes' use of it."""

from __future__ import annotations

import re
import tomllib

import pytest

from conftest import CONFIGS, ROOT
from sphsim.scene import params as P
from sphsim.scene.loader import _check_value, builtin_scene_text

DOC = ROOT / "docs" / "parameters.md"
SCENE_FILES = sorted(CONFIGS.glob("*.toml"))


def test_reference_page_is_up_to_date(cli):
    # regenerate with: sphsim params --markdown > docs/parameters.md
    res = cli("params", "--markdown")
    assert res.exit_code == 0
    text = DOC.read_text(encoding="utf-8")
    assert text == res.stdout, "docs/parameters.md is stale: run `sphsim params --markdown > docs/parameters.md`"
    assert text == P.reference_markdown() + "\n"


def _cells(row: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)\|", row.strip())[1:-1]]


def test_reference_page_tables_are_well_formed_and_complete():
    text = P.reference_markdown()
    sections = re.split(r"^## ", text, flags=re.M)[1:]
    seen = set()
    for sec in sections:
        head = re.match(r"`\[\[?(\w+)\]\]?`", sec)
        assert head, sec[:40]
        table = head.group(1)
        rows = [line for line in sec.splitlines() if line.startswith("| `")]
        for row in rows:
            cells = _cells(row)
            assert len(cells) == 6, f"a row with {len(cells)} cells (an unescaped | ?): {row}"
            seen.add(f"{table}.{cells[0].strip('`')}")
    assert seen == set(P.BY_NAME)


def test_every_parameter_is_listed_by_sphsim_params(cli):
    res = cli("params")
    assert res.exit_code == 0
    listed = {line.split()[0] for line in res.stdout.splitlines() if line.strip()}
    assert listed == set(P.BY_NAME)


def test_the_table_is_consistent():
    names = [p.name for p in P.PARAMS]
    assert len(names) == len(set(names))
    assert {p.table for p in P.PARAMS} == set(P.SINGLE_TABLES + P.ARRAY_TABLES)
    for p in P.PARAMS:
        assert p.kind in ("float", "int", "bool", "str", "vec", "list[str]", "bools"), p.name
        assert p.meaning and p.unit, p.name
        if p.lo is not None and p.hi is not None:
            assert p.lo <= p.hi, p.name
        if p.default is P.REQUIRED or p.default is P.AUTO:
            continue
        # every concrete default passes the loader's own check of a user value
        default = list(p.default) if isinstance(p.default, tuple) else p.default
        assert _check_value(p, default, 3, "params.py", p.name) == default, p.name
        if p.choices and p.kind != "list[str]":
            assert p.default in p.choices, p.name


def _scene_keys(raw: dict):
    for table, body in raw.items():
        items = body if isinstance(body, list) else [body]
        for item in items:
            assert isinstance(item, dict), f"{table} is not a table"
            for key in item:
                yield table, key


@pytest.mark.parametrize("path", SCENE_FILES, ids=lambda p: p.name)
def test_every_key_of_a_shipped_scene_is_in_the_table(path):
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    for table, key in _scene_keys(raw):
        assert table in P.SINGLE_TABLES + P.ARRAY_TABLES, f"{path.name}: [{table}]"
        assert f"{table}.{key}" in P.BY_NAME, f"{path.name}: [{table}] {key}"
        is_array = isinstance(raw[table], list)
        assert is_array == (table in P.ARRAY_TABLES), f"{path.name}: [{table}] written the wrong way"


def test_every_key_of_the_builtin_scene_is_in_the_table():
    raw = tomllib.loads(builtin_scene_text())
    for table, key in _scene_keys(raw):
        assert f"{table}.{key}" in P.BY_NAME


def test_configs_dambreak_is_the_builtin_scene_byte_for_byte():
    builtin = ROOT / "sphsim" / "scenes" / "dambreak.toml"
    assert (CONFIGS / "dambreak.toml").read_bytes() == builtin.read_bytes()
    assert builtin_scene_text() == builtin.read_text()  # and that is the file the package ships
