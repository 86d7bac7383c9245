"""The house: imports point down the layers of ARCHITECTURE.md (exactly as its codemap says: the
only exceptions it names are allowed), no module is part of an import circle (function-level
imports included), the pure model imports nothing heavy, and no folder holds more than 30 % of
the source."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import ROOT, parsed

PACKAGES = {
    "swarmsense": "swarmsense",
    "agents": "swarmsense.agents",
    "transport": "swarmsense.transport",
    "drivers": "swarmsense.drivers",
    "mission": "swarmsense.mission",
    "examples": "swarmsense.examples",
}

# What each part must not import (ARCHITECTURE.md's codemap), as module-name prefixes.
FORBIDDEN = {
    "swarmsense.agents": ["swarmsense.mission", "swarmsense.drivers", "swarmsense.transport"],
    "swarmsense.transport": ["swarmsense.agents", "swarmsense.mission", "swarmsense.drivers"],
    "swarmsense.drivers": ["swarmsense.agents", "swarmsense.mission", "swarmsense.transport"],
    "swarmsense.mission.model": ["swarmsense.mission.flight", "swarmsense.mission.results", "swarmsense.mission.swarm",
                                 "swarmsense.mission.live", "swarmsense.mission.cli", "swarmsense.transport",
                                 "swarmsense.drivers"],
    "swarmsense.mission.flight": ["swarmsense.mission.results", "swarmsense.mission.swarm", "swarmsense.mission.live",
                                  "swarmsense.mission.cli", "swarmsense.transport"],
    "swarmsense.mission.results": ["swarmsense.mission.swarm", "swarmsense.mission.live", "swarmsense.mission.cli",
                                   "swarmsense.transport", "swarmsense.drivers"],
    "swarmsense.mission.swarm": ["swarmsense.mission.live", "swarmsense.mission.cli"],
    "swarmsense.mission.live": ["swarmsense.mission.swarm", "swarmsense.mission.cli"],
}  # fmt: skip

# The exceptions the codemap names: (importer prefix, imported module) pairs allowed despite the above.
ALLOWED = {
    ("swarmsense.agents.mesh_bus", "swarmsense.transport"),  # the mesh bus drives EPOS over Zenoh
    ("swarmsense.agents.wire", "swarmsense.transport"),  # its messages' envelope
    ("swarmsense.agents.cohda_bus", "swarmsense.transport"),  # COHDA's steps over Zenoh
    ("swarmsense.agents.cohda_wire", "swarmsense.transport"),  # their envelope
    ("swarmsense.mission.model", "swarmsense.drivers.base"),  # the Tello's constants (15 s, 20 cm)
    ("swarmsense.mission.model", "swarmsense.drivers.frame"),  # (through drivers.base: no heavy import)
    ("swarmsense.mission.model", "swarmsense.drivers.state"),  # (through drivers.base: no heavy import)
    ("swarmsense.mission.model", "swarmsense.drivers.downward"),  # the camera's geometry (numpy, Pillow)
    ("swarmsense.mission.model", "swarmsense.drivers.vehicles"),  # a living map's vehicles (numpy, that geometry)
}
HEAVY = ("av", "matplotlib", "aiohttp", "zenoh", "mcap", "djitellopy", "rich")
"""Third-party packages the pure model (and what it imports) must not import at module level."""


def _modules() -> dict[str, Path]:
    """Every project module by its installed name (``agents/agent.py`` -> ``swarmsense.agents.agent``)."""
    found = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join([package, *parts])] = path
    return found


def _imports(path: Path, name: str, modules: dict[str, Path]) -> set[str]:
    """The project modules ``path`` imports anywhere in it (top level or inside functions)."""
    tree = parsed(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    targets: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(
                    package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else [])
                )
            targets.add(base)
            targets.update(f"{base}.{alias.name}" for alias in node.names)  # a submodule imported by name
    return {t for t in targets if t in modules and t != name}


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, name, modules) for name, path in modules.items()}


def test_nothing_outside_swarmsense_is_imported_by_its_old_top_level_name():
    for name, path in _modules().items():
        tree = parsed(path)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                assert node.module.split(".")[0] not in ("agents", "transport", "drivers", "mission"), (
                    name,
                    node.module,
                )


def test_no_module_is_part_of_an_import_circle():
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's strongly connected components
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in graph[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    assert not circles, circles


def test_every_layer_imports_only_the_layers_below_it():
    broken = []
    for name, targets in _graph().items():
        for part, forbidden in FORBIDDEN.items():
            if name == part or name.startswith(part + "."):
                broken += [(name, t) for t in targets for f in forbidden if _under(t, f) and not _allowed(name, t)]
    assert not broken, broken


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _allowed(importer: str, target: str) -> bool:
    return any(_under(importer, a) and _under(target, b) for a, b in ALLOWED)


def _top_level_imports(path: Path) -> set[str]:
    """The modules a file imports when it is imported (not those imported inside functions)."""
    names: set[str] = set()
    for node in parsed(path).body:
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_reading_a_mission_imports_nothing_heavy():
    """``model`` (what a mission is) reaches no video, plotting, web or mesh library at import time:
    every command reads a mission file, and an agent on an edge device pays for each import."""
    modules = _modules()
    seen: set[str] = set()
    todo = [m for m in modules if _under(m, "swarmsense.mission.model")]
    heavy = []
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        imported = _top_level_imports(modules[name])
        heavy += [(name, i) for i in imported if i.split(".")[0] in HEAVY]
        todo += [i for i in imported if i in modules]
    assert "swarmsense.drivers.base" in seen  # (the walk follows project imports)
    assert not heavy, heavy


def test_no_source_folder_holds_more_than_30_percent_of_the_source_lines():
    lines: dict[Path, int] = {}
    for path in _modules().values():
        lines[path.parent] = lines.get(path.parent, 0) + len(path.read_text(encoding="utf-8").splitlines())
    total = sum(lines.values())
    shares = {str(folder.relative_to(ROOT)): count / total for folder, count in lines.items()}
    assert max(shares.values()) <= 0.30, shares
