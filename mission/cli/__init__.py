"""The ``swarmsense`` command line, one module per command group (``planning``, ``swarm``,
``operator``) on ``common``. Every user mistake (a bad mission file, an unsupported
``epos.properties`` value) ends as one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from swarmsense.mission.cli import fleet, operator, planning, swarm
from swarmsense.mission.cli.common import UsageError, lazy_console


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmsense", description="UAV swarm intelligence for distributed sensing.")
    sub = parser.add_subparsers(dest="command", required=True)

    for group in (planning, swarm, operator, fleet):
        group.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the words as given (a re-run elsewhere needs them)
    # The errors a command can end with, imported once it is known to run (not for `--help`):
    from swarmsense.agents.agent import NoPlanSelectable
    from swarmsense.agents.properties import PropertiesError
    from swarmsense.mission.model.mission_file import MissionError
    from swarmsense.transport.bridge import MeshError
    from swarmsense.transport.config import MeshConfigError

    console = lazy_console()
    errors = lazy_console(stderr=True)
    try:
        return int(args.handler(args, console))
    except (MissionError, PropertiesError, UsageError, MeshConfigError) as exc:
        errors.print(f"swarmsense {args.command}: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 2
    except MeshError as exc:  # e.g. `land-all --connect` to an endpoint nobody listens on
        errors.print(f"swarmsense {args.command}: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 1
    except NoPlanSelectable as exc:
        errors.print(f"swarmsense {args.command}: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 1
    except KeyboardInterrupt:
        errors.print("interrupted")
        return 130
