"""The ``swarmsense`` command line.

Every user mistake (a bad mission file, an unsupported ``epos.properties`` value) ends as
one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from agents.agent import NoPlanSelectable
from agents.outputs import write_outputs
from agents.properties import PropertiesError, load_experiment
from agents.run import run_epos
from mission.config import MissionError, load_mission

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


class UsageError(Exception):
    """A user error to report in one line with exit code 2."""


def _progress(console: Console) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    )


def cmd_epos(args: argparse.Namespace, console: Console) -> int:
    conf = Path(args.conf)
    workdir = Path(args.datasets).resolve() if args.datasets else (conf.parent if args.relative else Path.cwd())
    experiment = load_experiment(conf, workdir, java_compat=args.java_compat)
    p = experiment.params
    with _progress(console) as progress:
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


def _summary_table(title: str, document: dict) -> Table:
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


def _totals(document: dict) -> str:
    return (
        f"RSS {document['rss']:.4f}, inefficiency {document['inefficiency'] * 100:.2f} %, "
        f"planned energy {document['energy_planned_j'] / 1000:.2f} kJ "
        f"(hover {document['power']['hover_w']:.2f} W, manoeuvre {document['power']['maneuver_w']:.2f} W)"
    )


def cmd_plan(args: argparse.Namespace, console: Console) -> int:
    from mission.planning import plan_mission, write_run_folder

    mission = load_mission(args.mission)
    result = plan_mission(mission, beta=args.beta, seed=args.seed)
    out = Path(args.out) if args.out else Path("runs") / f"{mission.mission.id}-plan-seed{result.seed}"
    document = write_run_folder(result, out)
    if args.json:
        console.print_json(json.dumps({k: document[k] for k in ("rss", "inefficiency", "energy_planned_j")}))
    else:
        console.print(
            _summary_table(f"{mission.mission.id}: beta {result.params.beta:g}, seed {result.seed}", document)
        )
        console.print(_totals(document))
    console.print(f"wrote {out}/")
    return 0


def cmd_demo(args: argparse.Namespace, console: Console) -> int:
    from mission.planning import plan_mission, write_run_folder

    path = EXAMPLES / "paper.toml"
    if not path.is_file():
        raise UsageError(f"demo: {path} is missing (run from a checkout of the repository)")
    mission = load_mission(path)
    out = Path(args.out)
    console.print(f"[bold]The paper's mission[/bold]: {path}")
    for name, beta in (("coordinated", 0.0), ("greedy", 1.0)):
        result = plan_mission(mission, beta=beta)
        document = write_run_folder(result, out / name)
        console.print(_summary_table(f"{name} (beta {beta:g})", document))
        console.print(f"{name}: {_totals(document)}")
    console.print("paper (one run): coordinated RSS 0.0057, 2.22 %, 35.53 kJ; greedy RSS 0.265, 26.11 %, 27.61 kJ")
    console.print(
        f"wrote {out}/coordinated and {out}/greedy (plans only: flying the plans comes with the flight executor)"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmsense", description="UAV swarm intelligence for distributed sensing.")
    sub = parser.add_subparsers(dest="command", required=True)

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

    plan = sub.add_parser("plan", help="generate every drone's plans and choose among them with EPOS, in-process")
    plan.add_argument("mission", help="mission file (TOML)")
    plan.add_argument("--out", help="run folder (default runs/<mission>-plan-seed<seed>)")
    plan.add_argument("--beta", type=float, help="override epos.beta (1 = the paper's greedy baseline)")
    plan.add_argument("--seed", type=int, help="override plans.seed")
    plan.add_argument("--json", action="store_true", help="print the headline figures as JSON")
    plan.set_defaults(handler=cmd_plan)

    demo = sub.add_parser("demo", help="the paper's mission, coordinated and greedy")
    demo.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    demo.set_defaults(handler=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    console = Console()
    errors = Console(stderr=True)
    try:
        return int(args.handler(args, console))
    except (MissionError, PropertiesError, UsageError) as exc:
        errors.print(f"swarmsense {args.command}: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 2
    except NoPlanSelectable as exc:
        errors.print(f"swarmsense {args.command}: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 1
    except KeyboardInterrupt:
        errors.print("interrupted")
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
