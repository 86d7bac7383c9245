"""Bad mission files, generated (hypothesis): the example mission with a key removed, added, or
given a value of another type or far out of range, or its TOML broken. Every one either loads
or is answered by ``plan``, ``launch --plan-only`` and ``fleet check`` with one line and exit 2;
none raises anything but ``MissionError`` (a traceback)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import tomllib
from conftest import EXAMPLES
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmsense.mission.cli import main
from swarmsense.mission.model.mission_file import MissionError, _toml_value, load_mission

PAPER_TEXT = (EXAMPLES / "paper.toml").read_text()
PAPER = tomllib.loads(PAPER_TEXT)
ODD = st.one_of(
    st.none(), st.booleans(), st.text(max_size=8), st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(min_size=1, max_size=4), st.integers(), max_size=2),
    st.sampled_from([0, -1, -(10**30), 10**30, 1e308, -1e308, 0.5, 2**63, float("inf"), float("nan")]),
)  # fmt: skip
"""Values of any type and far out of range (None deletes the key)."""
SEEN = {"cases": 0, "refused": 0}
pytestmark = [pytest.mark.slow, pytest.mark.heavy]  # (400 files and three commands on each refused one)


def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key's path in the mission (into tables and lists of tables)."""
    found = []
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else []
    for key, value in items:
        found.append((*prefix, key))
        found += _paths(value, (*prefix, key))
    return found


PATHS = _paths(PAPER)


def _edited(path: tuple, value: Any, extra: bool) -> dict:
    data = tomllib.loads(PAPER_TEXT)
    *parents, last = path
    holder = data
    for key in parents:
        holder = holder[key]
    if extra and isinstance(holder, dict):
        holder[f"{last}_x"] = 1  # an unknown key beside it
    elif value is None:
        del holder[last]
    else:
        holder[last] = value
    return data


def _text(data: dict) -> str:
    """TOML of ``data`` (tables in dotted headers; the mission's shape is two levels deep)."""
    lines = []
    for table, body in data.items():
        if not isinstance(body, dict):
            lines.insert(0, f"{table} = {_toml_value(body)}")
            continue
        lines.append(f"[{table}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in body.items() if v is not None]
    return "\n".join(lines) + "\n"


def _answered_in_one_line(path: Path, tmp: Path, capsys) -> None:
    for argv in (["plan", str(path), "--out", str(tmp / "run")], ["launch", str(path), "--plan-only", "--out",
                 str(tmp / "launch")], ["fleet", "check", str(path)]):  # fmt: skip
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "Traceback" not in err and err.startswith(f"swarmsense {argv[0]}"), err
    assert not (tmp / "run").exists() and not (tmp / "launch").exists()


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(PATHS), ODD, st.booleans(), st.integers(0, len(PAPER_TEXT)), st.integers(0, 5))
def test_a_mutated_mission_loads_or_gets_one_line_and_exit_2(tmp_path, capsys, path, value, extra, cut, how):
    mission = tmp_path / "m.toml"
    try:
        text = _text(_edited(path, value, extra))
    except (
        TypeError,
        ValueError,
        KeyError,
    ):  # (a value TOML cannot hold, such as nan in a list: the text breaks instead)
        text = PAPER_TEXT[:cut]
    if how == 0:
        text = text[:cut] + "= ]" + text[cut:]  # broken TOML
    mission.write_text(text, encoding="utf-8")
    SEEN["cases"] += 1
    try:
        load_mission(mission)
    except MissionError as exc:
        SEEN["refused"] += 1
        assert "\n" not in str(exc)
        _answered_in_one_line(mission, tmp_path, capsys)


def test_the_mutations_were_mostly_refused():
    """(Run after the property: it would pass vacuously if nothing were generated.)"""
    if SEEN["cases"] == 0:
        pytest.skip("the property test did not run in this session")
    print(f"{SEEN['cases']} mutated missions, {SEEN['refused']} refused with one line, none raised")
    assert SEEN["cases"] >= 300 and SEEN["refused"] >= SEEN["cases"] // 3, SEEN
