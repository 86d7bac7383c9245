"""Commands on files, with no mesh and no drones: ``epos`` (Java-EPOS-compatible runs), ``plan``
(the swarm's choice in one process), ``init`` (a mission file to start from) and ``report``."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import TYPE_CHECKING

from swarmsense.mission.cli.common import UsageError, example_mission, progress_bars

if TYPE_CHECKING:  # (rich: imported where a table is made)
    from rich.console import Console
    from rich.table import Table


def cmd_epos(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.agents.outputs import write_outputs
    from swarmsense.agents.properties import load_experiment
    from swarmsense.agents.run import run_epos

    conf = Path(args.conf)
    workdir = Path(args.datasets).resolve() if args.datasets else (conf.parent if args.relative else Path.cwd())
    experiment = load_experiment(conf, workdir, java_compat=args.java_compat)
    p = experiment.params
    with progress_bars(console) as progress:
        task = progress.add_task("EPOS", total=p.num_iterations)
        run = run_epos(
            experiment.plans,
            experiment.scores,
            p,
            experiment.target,
            on_iteration=lambda t: progress.update(task, completed=t + 1),
        )
    out = Path(args.out) if args.out else Path("output") / experiment.dataset.name
    write_outputs(out, [run])
    console.print(
        f"{len(experiment.plans)} agents x {experiment.plans[0].shape[0]} plans x {experiment.plans[0].shape[1]} dims, "
        f"{p.num_iterations} iterations, {p.global_cost}"
        + (f" ({p.scaling}{', java-compat' if p.java_compat else ''})" if p.global_cost == "RSS" else "")
        + f": global cost {run.global_cost[0]:.6g} -> {run.global_cost[-1]:.6g} in {run.seconds:.2f} s"
    )
    console.print(f"wrote {out}/")
    return 0


def summary_table(title: str, document: dict) -> Table:
    from rich.table import Table

    table = Table(title=title)
    for column in ("drone", "plan", "visited cells", "distance (m)", "flight (s)", "planned energy (J)"):
        table.add_column(column, justify="right")
    for drone in document["drones"]:
        table.add_row(
            str(drone["id"]),
            str(drone["plan_index"]),
            " ".join(map(str, drone["cells"])),
            f"{drone['distance_m']:.2f}",
            f"{drone['flight_s']:.1f}",
            f"{drone['energy_planned_j']:.0f}",
        )
    return table


def totals_line(document: dict) -> str:
    return (
        f"RSS {document['rss']:.4f}, inefficiency {document['inefficiency'] * 100:.2f} %, "
        f"planned energy {document['energy_planned_j'] / 1000:.2f} kJ "
        f"(hover {document['power']['hover_w']:.2f} W, manoeuvre {document['power']['maneuver_w']:.2f} W)"
    )


def cmd_plan(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.model.collective_plan import plan_mission
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.results.run_folder import write_run_folder

    mission = load_mission(args.mission)
    result = plan_mission(mission, beta=args.beta, seed=args.seed, choice=args.method)
    out = Path(args.out) if args.out else Path("runs") / f"{mission.mission.id}-plan-seed{result.seed}"
    document = write_run_folder(result, out)
    if mission.mission.slot_count > 1:
        from swarmsense.mission.results.slots_figure import slots_figure  # (matplotlib: only here)

        slot_s = float(mission.mission.slot_s or 0.0)
        slots_figure(out / "slots.png", document, mission.map.rows, mission.map.cols, slot_s)
    if args.json:
        console.print_json(json.dumps({k: document[k] for k in ("rss", "inefficiency", "energy_planned_j")}))
    else:
        title = f"{mission.mission.id}: {result.method}, beta {result.params.beta:g}, seed {result.seed}"
        console.print(summary_table(title, document))
        console.print(totals_line(document))
    console.print(f"wrote {out}/")
    return 0


def cmd_methods(args: argparse.Namespace, console: Console) -> int:
    """The choice methods and plan generators installed (``agents.choice``, ``model.generators``:
    the ``swarmsense.methods`` and ``swarmsense.generators`` entry points)."""
    from swarmsense.agents.choice import installed
    from swarmsense.agents.plugins import load_all
    from swarmsense.mission.model.generators import ENTRY_POINTS

    for name, found in installed().items():
        console.print(f"{name}  ({found.kind}) {found.summary}", markup=False, highlight=False, soft_wrap=True)
    for name, found in load_all(ENTRY_POINTS).items():
        console.print(f"{name}  (plan generator) {found.summary}", markup=False, highlight=False, soft_wrap=True)
    return 0


EXAMPLES = ("paper", "charging", "traffic")
"""The missions ``init --example`` writes (``examples/<name>.toml``, shipped in the package)."""


def cmd_init(args: argparse.Namespace, console: Console) -> int:
    """Write the annotated paper mission to start from; an existing file is kept unless ``--force``."""
    from swarmsense.mission.model.mission_file import MissionError, load_mission

    target = Path(args.file)
    if target.exists() and not args.force:
        raise UsageError(f"{target} exists; give --force to overwrite it")
    if target.suffix != ".toml":
        raise UsageError(f"{target}: a mission file ends in .toml")
    if args.drones is not None and args.example != "paper":
        raise UsageError("--example: --drones writes a paper mission scaled up; give one or the other")
    if args.drones is not None:
        from swarmsense.mission.model.scaled import scaled_mission

        rows, cols = _grid(args.grid) if args.grid else (None, None)
        if args.max_airborne < 1:
            raise UsageError("--max-airborne must be at least 1")
        try:
            name = re.sub(r"[^A-Za-z0-9_\-]", "-", target.stem)[:64] or "scaled"
            text = scaled_mission(args.drones, (rows, cols), max_airborne=args.max_airborne, mission_id=name)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    else:
        text = example_mission(f"{args.example}.toml").read_text(encoding="utf-8")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{target}: cannot write it ({exc.strerror})") from None
    if args.drones is not None:
        try:
            mission = load_mission(target)
        except MissionError as exc:
            raise UsageError(str(exc)) from None
        console.print(
            f"wrote {target}: {args.drones} emulated drones on a {mission.map.rows} x {mission.map.cols} map, "
            f"{mission.execution.max_airborne} in the air at once. Next: swarmsense launch {target} --speed 50",
            highlight=False,
        )
        return 0
    if args.example != "paper":
        console.print(f"wrote {target}: the {args.example} example, annotated. Next: swarmsense plan {target}")
        return 0
    console.print(
        f"wrote {target}: the paper's mission, every table explained. Next: swarmsense plan {target} "
        f"(EPOS in one process), or swarmsense launch {target} --speed 50 (10 emulated drones)",
        highlight=False,
    )
    return 0


def _grid(text: str) -> tuple[int, int]:
    rows, _, cols = text.lower().partition("x")
    if not (rows.isdigit() and cols.isdigit()):
        raise UsageError(f"--grid {text!r}: expected ROWSxCOLS, e.g. 10x10")
    return int(rows), int(cols)


def cmd_report(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.results.report import ReportError, write_comparison, write_report

    run_dir = Path(args.run_dir)
    if args.recording:
        _rebuild(run_dir, Path(args.recording), args.mission, console)
    cases = [c for c in ("coordinated", "greedy") if (run_dir / c / "results.json").is_file()]
    try:
        if not (run_dir / "results.json").is_file() and cases:
            for case in cases:
                console.print(f"wrote {write_report(run_dir / case)}")
            index = write_comparison(run_dir, cases)
        else:
            index = write_report(run_dir)
    except (ReportError, KeyError) as exc:
        raise UsageError(str(exc)) from None
    console.print(f"wrote {index}")
    return 0


def _rebuild(run_dir: Path, recording: Path, mission_file: str | None, console: Console) -> None:
    """Put ``run_dir`` together from ``recording`` where the agents' records are not there."""
    from swarmsense.mission.live.rebuild import RebuildError, rebuild_run
    from swarmsense.mission.model.mission_file import MissionError, load_mission
    from swarmsense.mission.results.assemble import IncompleteRun

    source = Path(mission_file) if mission_file else run_dir / "mission.toml"
    if not source.is_file():
        raise UsageError(f"{run_dir}: no mission.toml; say which mission the recording is of (--mission FILE)")
    try:
        mission = load_mission(source)
        done = rebuild_run(recording, run_dir, mission)
    except (MissionError, RebuildError, IncompleteRun) as exc:
        raise UsageError(str(exc)) from None
    for line in done.lines():
        console.print(line, markup=False, highlight=False)


def cmd_calibrate(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.model.power import power_model
    from swarmsense.mission.results.calibration import CalibrationError, calibrate, calibrated_mission

    mission = load_mission(args.mission)
    runs = [Path(r) for r in args.run_dir]
    for run in runs:
        if not (run / "agents").is_dir():
            raise UsageError(f"{run}: no agents/ folder (not a flown run folder of launch or demo)")
    out = Path(args.out)
    if out.suffix != ".toml":
        raise UsageError(f"--out {out}: a mission file ends in .toml")
    if out.resolve() == Path(args.mission).resolve():
        raise UsageError(f"--out {out} is the mission itself: write the calibrated mission beside it")
    try:
        fits, fleet = calibrate(runs, mission)
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None
    model = power_model(mission.drone)
    from rich.table import Table

    table = Table(title=f"fitted to {len(runs)} run(s); the model: hover {model.hover_w:.2f} W, "
                  f"manoeuvre {model.maneuver_w:.2f} W, takeoff/landing not in it")  # fmt: skip
    for column in ("drone", "hover W", "manoeuvre W", "takeoff/landing J", "readings", "trips", "rms J"):
        table.add_column(column, justify="right")
    for drone, fit in [*sorted(fits.items()), (None, fleet)]:
        table.add_row(
            "all together" if drone is None else str(drone) + (" (fleet's)" if fit.pooled else ""),
            f"{fit.hover_w:.2f} +- {fit.hover_sigma_w:.2f}",
            f"{fit.maneuver_w:.2f} +- {fit.maneuver_sigma_w:.2f}",
            f"{fit.takeoff_landing_j:.0f} +- {fit.takeoff_landing_sigma_j:.0f}",
            str(fit.points), str(fit.trips), f"{fit.residual_rms_j:.0f}",
        )  # fmt: skip
    if args.json:
        print(json.dumps({"drones": {str(d): f.to_json() for d, f in fits.items()}, "fleet": fleet.to_json()}))
    else:
        console.print(table)
    out.write_text(calibrated_mission(mission, fits, runs), encoding="utf-8")
    load_mission(out)  # what was written loads back
    if not args.json:
        console.print(f"wrote {out}: the mission with each drone's fitted power", highlight=False)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add this group's commands to the ``swarmsense`` parser."""
    epos = sub.add_parser("epos", help="run a Java EPOS epos.properties on an EPOS dataset")
    epos.add_argument("conf", help="epos.properties")
    epos.add_argument("--out", help="output folder (default output/<dataset>)")
    epos.add_argument("--datasets", help="folder holding datasets/<dataset> (default: the working directory)")
    epos.add_argument(
        "--relative", action="store_true", help="resolve datasets/ next to CONF instead of the working directory"
    )
    epos.add_argument(
        "--java-compat", action="store_true", help="reproduce the Java RSS defect (target always z-scored)"
    )
    epos.set_defaults(handler=cmd_epos)

    plan = sub.add_parser("plan", help="generate every drone's plans and choose among them (EPOS), in-process")
    plan.add_argument("mission", help="mission file (TOML)")
    plan.add_argument("--out", help="run folder (default runs/<mission>-plan-seed<seed>)")
    plan.add_argument("--beta", type=float, help="override epos.beta (1 = the paper's greedy baseline)")
    plan.add_argument("--seed", type=int, help="override plans.seed")
    plan.add_argument("--method", help="a choice method over the mission's [choice] method (swarmsense methods)")
    plan.add_argument("--json", action="store_true", help="print the headline figures as JSON")
    plan.set_defaults(handler=cmd_plan)

    methods = sub.add_parser("methods", help="the choice methods and plan generators installed, a line each")
    methods.set_defaults(handler=cmd_methods)

    init = sub.add_parser("init", help="write an annotated mission file to start from (the paper's setup)")
    init.add_argument("file", help="the mission file to write (FILE.toml)")
    init.add_argument("--force", action="store_true", help="overwrite an existing file")
    init.add_argument(
        "--drones", type=int, metavar="N", help="instead: a mission of N emulated drones on a map that grows with them"
    )
    init.add_argument(
        "--grid", metavar="RxC", help="with --drones: the map's rows x columns (default: ~1 cell per drone)"
    )
    init.add_argument(
        "--max-airborne", type=int, default=1, metavar="K", help="with --drones: drones in the air at once (1)"
    )
    init.add_argument(
        "--example", choices=EXAMPLES, default="paper",
        help="which shipped mission: paper (default), charging (3 slots, 2 stations: plans over time) or traffic "
        "(the paper's map with moving vehicles, counted)",
    )  # fmt: skip
    init.set_defaults(handler=cmd_init)

    report = sub.add_parser("report", help="regenerate a run folder's report/ from its records (no mesh, no drones)")
    report.add_argument("run_dir", help="a run folder of plan, launch or demo (a demo folder: both cases)")
    report.add_argument(
        "--recording",
        help="an MCAP recording of the run (watch --record, launch's recording.mcap): the agents' folders, "
        "frames and results.json missing from RUN_DIR are written from it first (a deployment's agents "
        "keep their records on their own machines)",
    )
    report.add_argument("--mission", help="the mission file, if RUN_DIR has no mission.toml yet (with --recording)")
    report.set_defaults(handler=cmd_report)

    calibrate = sub.add_parser(
        "calibrate", help="fit each drone's hover and manoeuvre power and takeoff/landing energy to flown runs"
    )
    calibrate.add_argument("run_dir", nargs="+", help="flown run folders (launch, or a demo case folder)")
    calibrate.add_argument("--mission", required=True, help="the mission file to calibrate (TOML)")
    calibrate.add_argument("--out", required=True, help="the calibrated mission file to write (TOML)")
    calibrate.add_argument("--json", action="store_true", help="print the fits as JSON")
    calibrate.set_defaults(handler=cmd_calibrate)
