"""Plug-ins found through Python entry points: one lookup for every plug-in point.

A plug-in point is an entry-point group (``swarmsense.methods``, ``swarmsense.generators``); an
entry names a class (made with no arguments) or an instance. Looking is cheap but not free (every
installed distribution's metadata is read), so callers skip it for their built-in default.
"""

from __future__ import annotations

from typing import Any


def names(group: str) -> list[str]:
    """The names registered in ``group``, without loading them."""
    from importlib.metadata import entry_points

    return sorted({e.name for e in entry_points(group=group)})


def load(group: str, name: str) -> Any | None:
    """The plug-in ``name`` of ``group`` (made, if the entry names a class), or None if there is none."""
    from importlib.metadata import entry_points

    entry = next((e for e in entry_points(group=group) if e.name == name), None)
    if entry is None:
        return None
    loaded = entry.load()
    return loaded() if isinstance(loaded, type) else loaded


def load_all(group: str) -> dict[str, Any]:
    """Every plug-in of ``group``, by name."""
    return {name: load(group, name) for name in names(group)}
