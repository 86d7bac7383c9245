"""The ``swarmsense`` command line, one module per command group (``planning``, ``swarm``,
``operator``) on ``common``. Every user mistake (a bad mission file, an unsupported
``epos.properties`` value) ends as one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from types import FrameType

from swarmsense.mission.cli.common import UsageError, lazy_console


def build_parser() -> argparse.ArgumentParser:
    from swarmsense.mission.cli import experiment, fleet, operator, planning, swarm, traffic

    parser = argparse.ArgumentParser(prog="swarmsense", description="UAV swarm intelligence for distributed sensing.")
    sub = parser.add_subparsers(dest="command", required=True)

    for group in (planning, swarm, operator, fleet, experiment, traffic):
        group.register(sub)
    return parser


def _exit_stopped(signum: int, _frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


@contextmanager
def stopped_means_exit() -> Iterator[None]:
    """A SIGTERM before a command takes it over ends the command with ``128 + 15`` (a stop's code).

    Its default action kills the process, which the caller sees as -15: an agent stopped while it
    still imported and planned (half a second) broke the documented "143 for a stop" for no reason.
    A command that flies replaces this with its own handling (``stopping.handle_stop_signals``);
    the previous handler comes back when the command returns (``main`` runs inside tests too).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous: Callable[[int, FrameType | None], object] | int | None = signal.signal(signal.SIGTERM, _exit_stopped)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def main(argv: Sequence[str] | None = None) -> int:
    with stopped_means_exit():
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the words as given (a re-run elsewhere needs them)
    # The errors a command can end with, imported once it is known to run (not for `--help`):
    from swarmsense.agents.agent import NoPlanSelectable
    from swarmsense.agents.choice import MethodError
    from swarmsense.agents.properties import PropertiesError
    from swarmsense.mission.model.mission_file import MissionError
    from swarmsense.transport.bridge import MeshError
    from swarmsense.transport.config import MeshConfigError

    console = lazy_console()
    errors = lazy_console(stderr=True)
    try:
        return int(args.handler(args, console))
    except (MissionError, PropertiesError, UsageError, MeshConfigError, MethodError) as exc:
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
