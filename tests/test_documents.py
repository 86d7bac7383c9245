"""Documents that stay true: ARCHITECTURE.md's codemap names every module there is, its timer
table gives each named timer constant its value; no file points outside the repository
(``../shared``); the README stays a short user's document that starts with its two commands."""

from __future__ import annotations

import re
from pathlib import Path

from conftest import ROOT

CODEMAP_FOLDERS = {
    "agents/": "agents",
    "transport/": "transport",
    "drivers/": "drivers",
    "mission/model/": "mission/model",
    "mission/flight/": "mission/flight",
    "mission/results/": "mission/results",
    "mission/swarm/": "mission/swarm",
    "mission/live/": "mission/live",
}


def _codemap_rows() -> dict[str, str]:
    text = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    rows = {}
    for line in text.splitlines():
        match = re.match(r"\| `([a-z/]+/)` \| (.*?) \| (.*) \|$", line)
        if match:
            rows[match.group(1)] = match.group(2)
    return rows


def test_the_codemap_names_every_module_of_each_folder():
    rows = _codemap_rows()
    for row, folder in CODEMAP_FOLDERS.items():
        assert row in rows, f"ARCHITECTURE.md has no codemap row for {row}"
        named = set(re.findall(r"`([a-z_]+)(?:\.py)?`", rows[row]))
        modules = {p.stem for p in (ROOT / folder).glob("*.py") if p.stem != "__init__"}
        missing = modules - named
        assert not missing, f"{row}: modules the codemap does not name: {sorted(missing)}"


def test_no_file_points_outside_the_repository():
    """A clone has no ``../shared``: what the code relies on from there lives in ``docs/``."""
    found = []
    top = [p for p in ROOT.iterdir() if p.name not in {".git", ".venv", "runs", "output", "build", "dist"}]
    for path in (f for t in top for f in ([t] if t.is_file() else t.rglob("*"))):
        if path.suffix not in {".py", ".md", ".toml", ".sh", ".txt", ".html", ".service", ".json5"}:
            continue
        if path.resolve() == Path(__file__).resolve() or not path.is_file():
            continue  # (this file names what it looks for)
        if "../shared" in path.read_text(encoding="utf-8", errors="replace"):
            found.append(str(path.relative_to(ROOT)))
    assert not found, found


def test_the_readme_is_short_and_starts_with_its_two_commands():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= 350, len(lines)
    blocks = re.findall(r"```bash\n(.*?)\n```", "\n".join(lines[:20]), flags=re.S)
    assert len(blocks) == 2 and "swarmsense demo" in blocks[0] and "pytest" in blocks[1], blocks


def test_every_document_the_readme_links_exists():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        if "://" not in target:
            assert (ROOT / target).exists(), target
    for doc in ("docs/guide.md", "docs/benchmarks.md", "CHANGELOG.md", "docs/tello-facts.md"):
        assert (ROOT / doc).is_file(), doc


def test_docs_cited_in_the_code_exist():
    cited = set()
    for folder in ("agents", "transport", "drivers", "mission", "tests"):
        for path in Path(ROOT / folder).rglob("*.py"):
            cited.update(re.findall(r"docs/([a-z\-]+\.md)", path.read_text(encoding="utf-8")))
    missing = sorted(c for c in cited if not (ROOT / "docs" / c).is_file())
    assert cited and not missing, missing


TIMERS = {
    "drivers.base": ["AUTOLAND_S", "LONGEST_SILENCE_S"],
    "drivers.frames": ["RECEIVE_TIMEOUT_S"],
    "transport.membership": ["CONFIRM_S"],
    "mission.flight.executor": ["AIRSPACE_POLL_S", "MIN_FRAME_WAIT_S"],
    "mission.flight.deconflict": ["FROZEN_S"],
    "mission.swarm.monitor": ["GRACE_S"],
    "mission.swarm.airspace_board": ["SPANS_WAIT_S"],
    "mission.swarm.launcher": ["STOP_GRACE_S", "STOP_LANDING_S"],
    "mission.swarm.records_feed": ["FLUSH_S"],
    "mission.swarm.fleet_check": ["VIDEO_WAIT_S"],
    "mission.swarm.netns": ["STOP_S"],
}
"""Named timer constants and their modules (under ``swarmsense.``): each has a row of the table."""


def test_the_timer_table_gives_each_named_constant_its_value():
    import importlib

    table = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8").split("## Timers and their clocks")[1]
    rows = [line for line in table.splitlines() if line.startswith("| ")]
    for module, names in TIMERS.items():
        loaded = importlib.import_module(f"swarmsense.{module}")
        for name in names:
            value = getattr(loaded, name)
            row = next((r for r in rows if name in r), None)
            assert row is not None, f"no row of the timer table names {name}"
            value_cell = row.split("|")[2]
            assert f"{value:g} s" in value_cell or f"{value:g} s" in row, (name, value, row)
