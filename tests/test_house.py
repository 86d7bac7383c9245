"""The house's size rules: no function over 80 lines, no parameter list over 6 (the package only).

Long functions and long parameter lists were where the weight sat (issue "The house, second
pass"). What still breaks a rule is listed below by name, with its size when it was listed: the
list may only shrink. A function that grows past its listed size, or a new one over a rule,
fails here.
"""

from __future__ import annotations

import ast
import functools

from conftest import ROOT, parsed

FOLDERS = ("agents", "transport", "drivers", "mission", "swarmsense")
MAX_LINES = 80
MAX_PARAMS = 6

STILL_LONG: dict[str, int] = {}
"""Functions still over ``MAX_LINES`` (lines, nested definitions included): the debt left."""

STILL_WIDE: dict[str, int] = {}
"""Functions still taking more than ``MAX_PARAMS`` parameters (``self`` and ``cls`` not counted)."""


@functools.cache
def _functions() -> tuple[tuple[str, int, int], ...]:
    """(``path:Qualified.name``, lines, parameters) of every function in the package."""
    return tuple(
        found
        for folder in FOLDERS
        for path in sorted((ROOT / folder).rglob("*.py"))
        for found in _walk(parsed(path), f"{path.relative_to(ROOT).as_posix()}:", "")
    )


def _walk(node: ast.AST, where: str, prefix: str):
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.ClassDef):
            yield from _walk(child, where, f"{prefix}{child.name}.")
        elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
            args = child.args
            names = [a.arg for a in (*args.posonlyargs, *args.args, *args.kwonlyargs)]
            params = len([n for n in names if n not in ("self", "cls")])
            assert child.end_lineno is not None
            yield f"{where}{prefix}{child.name}", child.end_lineno - child.lineno + 1, params
            yield from _walk(child, where, f"{prefix}{child.name}.")


def test_no_function_is_longer_than_80_lines_but_the_listed_ones_and_none_grows():
    found = {name: lines for name, lines, _ in _functions() if lines > MAX_LINES}
    grown = {name: lines for name, lines in found.items() if lines > STILL_LONG.get(name, MAX_LINES)}
    assert not grown, f"over {MAX_LINES} lines (or longer than listed): {grown}"


def test_no_parameter_list_is_longer_than_6_but_the_listed_ones_and_none_grows():
    found = {name: params for name, _, params in _functions() if params > MAX_PARAMS}
    grown = {name: n for name, n in found.items() if n > STILL_WIDE.get(name, MAX_PARAMS)}
    assert not grown, f"over {MAX_PARAMS} parameters (or more than listed): {grown}"


def test_the_lists_of_what_is_left_name_only_what_is_still_there():
    """A function fixed (or gone) leaves the list, so that the debt shown is the debt there is."""
    long = {name for name, lines, _ in _functions() if lines > MAX_LINES}
    wide = {name for name, _, params in _functions() if params > MAX_PARAMS}
    assert set(STILL_LONG) == long, set(STILL_LONG) ^ long
    assert set(STILL_WIDE) == wide, set(STILL_WIDE) ^ wide
