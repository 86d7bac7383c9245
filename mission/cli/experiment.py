"""``swarmsense experiment SWEEP.toml --out DIR``: a sweep of runs (``results.sweep``), its table
and its page (``results.sweep_report``)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

from swarmsense.mission.cli.common import UsageError, progress_bars

if TYPE_CHECKING:
    from rich.console import Console


def cmd_experiment(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.results.sweep import SweepError, load_sweep, pending, run_sweep, write_table
    from swarmsense.mission.results.sweep_report import summary, write_sweep_report

    out = Path(args.out)
    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers must be at least 1")
    try:
        sweep = load_sweep(Path(args.sweep), out)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    todo = pending(sweep, out)
    failed: list[str] = []
    started = time.perf_counter()
    console.print(f"{len(sweep.cells)} runs, {len(sweep.cells) - len(todo)} done before", highlight=False)
    with progress_bars(console) as progress:
        task = progress.add_task("experiment", total=len(todo))

        def done(cell, error: str | None) -> None:
            if error is not None:
                failed.append(f"{cell.name}: {error}")
            progress.advance(task)

        run_sweep(sweep, out, done, workers=args.workers or _flown_workers(sweep, todo, console))
    rows = write_table(sweep, out)
    page = write_sweep_report(out, rows, f"experiment {Path(args.sweep).stem}") if rows else None
    from rich.table import Table

    header, table, _ = summary(rows) if rows else ([], [], {})
    shown = Table(title=f"medians [95 % interval] over the seeds, {time.perf_counter() - started:.1f} s")
    for column in header:
        shown.add_column(column, justify="right")
    for row in table:
        shown.add_row(*row)
    console.print(shown)
    for line in failed:
        console.print(f"failed: {line}", markup=False, highlight=False)
    console.print(f"wrote {out / 'results.csv'}" + (f" and {page}" if page else ""), highlight=False)
    return 1 if failed else 0


def _flown_workers(sweep, todo, console: Console) -> int:
    """Launches at once for a flown sweep without ``--workers``: what the last launch's measure of this
    machine says it holds for the largest fleet of the sweep (``swarm.pace``); 0 for a plan-only one."""
    if not sweep.fly or not todo:
        return 0
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.swarm import pace
    from swarmsense.mission.swarm.launcher import usable_cores

    largest = max(len(load_mission(path).fleet.ids) for path in {cell.path for cell in todo})
    measured = pace.load()
    held = min(len(todo), pace.launches_held(measured, largest, sweep.speed, usable_cores()))
    why = "no launch measured this machine yet" if measured is None else "as the last launch's measure says"
    console.print(f"flying {held} cells at once ({why}; --workers N to choose)", highlight=False)
    return held


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``experiment`` to the ``swarmsense`` parser."""
    experiment = sub.add_parser(
        "experiment", help="a sweep: missions x methods x seeds x beta x fleet sizes, a table and a page"
    )
    experiment.add_argument("sweep", help="the sweep file (TOML, an [experiment] table)")
    experiment.add_argument("--out", required=True, help="the sweep's folder (a run already in it is not run again)")
    experiment.add_argument(
        "--workers",
        type=int,
        help="plan-only: worker processes (default: the cores); flown: launches at once (default: what this "
        "machine's last launch measured it holds)",
    )
    experiment.set_defaults(handler=cmd_experiment)
