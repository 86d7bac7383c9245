"""``swarmsense experiment SWEEP.toml --out DIR``: the product of missions x methods x seeds x beta x
fleet sizes, each cell a run folder, and one tidy table of them all.

The sweep file's ``[experiment]`` table names ``missions`` (example names such as ``"paper"`` or
paths relative to the sweep file), ``methods`` and ``seeds``, and optionally ``betas`` (EPOS's beta
for the methods that take one; none: the mission's), ``drones`` (fleet sizes: the mission's fleet
replaced by drones 1..N, emulated, each on a loopback address of its own, pads laid out by default;
none: the mission's fleet),
``fly`` (false: plan-only) and ``speed`` (the time factor of a flown cell, 50).

Each cell is ``DIR/runs/<mission>-<method>-seed<S>[-beta<B>][-drones<N>]/``, a ``plan`` (or
``launch``) run folder; a cell whose folder holds ``results.json`` is done and is not run again,
so an interrupted sweep goes on where it stopped. Plan-only cells run in worker processes, as many
as the machine has cores; flown cells as ``--workers`` launches at once (each emulated world on
addresses of its own; the command's default: what the machine's last launch measured it holds).
``DIR/results.csv`` has a row per cell: ``mission``, ``method``, ``seed``, ``beta``, ``drones``,
then every number of its ``results.json`` (nested keys joined with dots: ``epos.seconds``).
"""

from __future__ import annotations

import csv
import itertools
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from swarmsense.mission.model.mission_file import describe_error, load_mission, parse_mission, tomllib

FLOWN_TIMEOUT_S = 3600.0
"""Real seconds a flown cell's ``launch`` may take before it is stopped (and the sweep goes on)."""


class SweepError(ValueError):
    """A sweep file that cannot be run; ``str()`` is one line naming the field."""


class ExperimentSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    missions: list[str] = Field(min_length=1)
    methods: list[str] = Field(min_length=1)
    seeds: list[int] = Field(min_length=1)
    betas: list[float] | None = Field(default=None, min_length=1)
    drones: list[int] | None = Field(default=None, min_length=1)
    fly: bool = False
    speed: float = Field(default=50.0, gt=0, le=1000)


@dataclass(frozen=True)
class Cell:
    """One run of the sweep: which mission file (its fleet sized already), method, seed and beta."""

    mission: str
    drones: int | None
    path: Path
    method: str
    seed: int
    beta: float | None

    @property
    def name(self) -> str:
        beta = "" if self.beta is None else f"-beta{self.beta:g}"
        size = "" if self.drones is None else f"-drones{self.drones}"
        return f"{self.mission}-{self.method}-seed{self.seed}{beta}{size}"


@dataclass(frozen=True)
class Sweep:
    cells: list[Cell]
    fly: bool
    speed: float


def load_sweep(path: Path, out: Path) -> Sweep:
    """Read ``path``'s ``[experiment]``, write each (mission, fleet size) into ``out/missions/``, and
    list the cells; ``SweepError`` (one line, the field named) for what cannot be run."""
    from swarmsense.agents.choice import MethodError, installed, mesh_protocol

    spec = _spec(path)
    methods = installed()
    for name in spec.methods:
        if name not in methods:
            raise SweepError(f"{path}: experiment.methods: {name!r} is not installed ({', '.join(methods)})")
        try:
            if spec.fly:
                mesh_protocol(name)
        except MethodError:
            said = f"{path}: experiment.methods: {name!r} does not run over the mesh; flown cells do"
            raise SweepError(said) from None
    missions = [(label, n, f) for label, source in _sources(path, spec) for n, f in _sized(source, label, spec, out)]
    betas: list[float | None] = list(spec.betas) if spec.betas else [None]
    grid = itertools.product(missions, spec.methods, spec.seeds, betas)
    cells = [Cell(label, n, file, method, seed, beta) for (label, n, file), method, seed, beta in grid]
    return Sweep(cells, spec.fly, spec.speed)


def _spec(path: Path) -> ExperimentSpec:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SweepError(f"{path}: cannot read the sweep file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML: {exc}") from None
    if not isinstance(data.get("experiment"), dict):
        raise SweepError(f"{path}: experiment: is missing (an [experiment] table)")
    try:
        spec = ExperimentSpec.model_validate(data["experiment"])
    except ValidationError as exc:
        raise SweepError(f"{path}: experiment.{describe_error(dict(exc.errors()[0]))}") from None
    for name, values, low, high in (("seeds", spec.seeds, 0, 2**31), ("betas", spec.betas, 0, 1),
                                    ("drones", spec.drones, 1, 250)):  # fmt: skip
        bad = [v for v in values or [] if not low <= v <= high]
        if bad:
            raise SweepError(f"{path}: experiment.{name}: {bad[0]!r} is not from {low} to {high}")
    return spec


def _sources(path: Path, spec: ExperimentSpec) -> Iterator[tuple[str, Path]]:
    """Each mission's label (its file's stem) and file: an example's name, or a path from the sweep file."""
    for entry in spec.missions:
        named = Path(str(_examples() / f"{entry}.toml"))
        source = named if "/" not in entry and not entry.endswith(".toml") and named.is_file() else path.parent / entry
        if not source.is_file():
            raise SweepError(f"{path}: experiment.missions: {entry!r} is neither an example nor a file")
        yield source.stem, source


def _examples() -> Path:
    import importlib.resources

    return Path(str(importlib.resources.files("swarmsense.examples")))


def _sized(source: Path, label: str, spec: ExperimentSpec, out: Path) -> Iterator[tuple[int | None, Path]]:
    """The mission file of each fleet size, written into ``out/missions/`` (validated as it is)."""
    folder = out / "missions"
    folder.mkdir(parents=True, exist_ok=True)
    load_mission(source)  # (its own errors first, named by its file)
    sizes: list[int | None] = list(spec.drones) if spec.drones else [None]
    for n in sizes:
        data = tomllib.loads(source.read_text(encoding="utf-8"))
        if isinstance(data.get("map", {}).get("image"), str):  # (the copy lives elsewhere: its picture's path whole)
            data["map"]["image"] = str((source.parent / data["map"]["image"]).resolve())
        if n is not None:
            data["fleet"]["drones"] = [{"id": k} for k in range(1, n + 1)]
        mission = parse_mission(data, f"{source}" + (f" with {n} drones" if n else ""), str(source.parent))
        if spec.fly and mission.mission.slot_count > 1:
            raise SweepError(
                f"experiment.fly: mission {label!r} ({source}) is over {mission.mission.slot_count} slots: "
                "plan it (fly = false), or fly it with launch: a flown sweep over slots is not built"
            )
        target = folder / (f"{label}.toml" if n is None else f"{label}-drones{n}.toml")
        target.write_text(mission.effective_toml(), encoding="utf-8")
        yield n, target


def pending(sweep: Sweep, out: Path) -> list[Cell]:
    """The cells not done yet (no ``results.json`` in their folder)."""
    return [c for c in sweep.cells if not (out / "runs" / c.name / "results.json").is_file()]


def run_sweep(sweep: Sweep, out: Path, on_done: Callable[[Cell, str | None], None], workers: int = 0) -> None:
    """Run every pending cell; ``on_done(cell, error)`` after each (error: None, or why it failed)."""
    todo = pending(sweep, out)
    if sweep.fly:  # (each cell a ``launch`` process: threads wait on them)
        with ThreadPoolExecutor(max_workers=workers or 1) as threads:
            flown = {threads.submit(_fly_cell, cell, out / "runs" / cell.name, sweep.speed): cell for cell in todo}
            for future in as_completed(flown):
                on_done(flown[future], future.result())
        return
    with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        futures = {pool.submit(plan_cell, cell, out / "runs" / cell.name): cell for cell in todo}
        for future in as_completed(futures):
            on_done(futures[future], future.result())


def plan_cell(cell: Cell, folder: Path) -> str | None:
    """One plan-only cell, in a worker process: its run folder (None), or why it failed."""
    from swarmsense.mission.model.collective_plan import plan_mission
    from swarmsense.mission.results.run_folder import write_run_folder

    try:
        result = plan_mission(load_mission(cell.path), beta=cell.beta, seed=cell.seed, choice=cell.method)
        write_run_folder(result, folder)
    except Exception as exc:  # (a plug-in's own error too: this cell failed, the sweep goes on)
        return f"{type(exc).__name__}: {exc}"
    return None


def _fly_cell(cell: Cell, folder: Path, speed: float) -> str | None:
    command = [sys.executable, "-m", "swarmsense", "launch", str(cell.path), "--method", cell.method,
               "--seed", str(cell.seed), "--speed", f"{speed:g}", "--out", str(folder)]  # fmt: skip
    if cell.beta is not None:
        command += ["--beta", f"{cell.beta:g}"]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=FLOWN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"launch ran past {FLOWN_TIMEOUT_S:g} s"
    if done.returncode not in (0, 4):
        return f"launch exited {done.returncode}: {(done.stderr.strip().splitlines() or [''])[-1]}"
    return None


def numbers(document: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """Every number of a ``results.json`` document, nested keys joined with dots (lists left out)."""
    found: dict[str, float] = {}
    for key, value in document.items():
        name = f"{prefix}{key}"
        if isinstance(value, bool):
            continue
        if isinstance(value, int | float):
            found[name] = value
        elif isinstance(value, dict):
            found.update(numbers(value, f"{name}."))
    return found


def write_table(sweep: Sweep, out: Path) -> list[dict[str, Any]]:
    """``out/results.csv``, a row per done cell (the first columns say which), and the rows."""
    import json

    rows = []
    fleets: dict[Path, int] = {}  # (each mission file read once, not once per cell)
    for cell in sweep.cells:
        path = out / "runs" / cell.name / "results.json"
        if not path.is_file():
            continue
        figures = numbers(json.loads(path.read_text(encoding="utf-8")))
        beta = figures.get("beta") if cell.beta is None else cell.beta
        if cell.path not in fleets:
            fleets[cell.path] = len(load_mission(cell.path).fleet.ids)
        drones = fleets[cell.path]
        head = {"mission": cell.mission, "method": cell.method, "seed": cell.seed, "beta": beta, "drones": drones}
        rows.append({**head, **{k: v for k, v in figures.items() if k not in head}})
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with open(out / "results.csv", "w", encoding="utf-8", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    return rows
