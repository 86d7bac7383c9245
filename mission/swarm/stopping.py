"""An operator's stop (SIGINT, SIGTERM), as the agent and the launcher take it.

Only the first signal counts: a second one (a nervous Ctrl-C) does not cut the motors of a
landing drone; ``land-all --emergency --yes`` stays the only way to do that. A process started
with SIGINT ignored (a background job of a script) keeps ignoring it and stops on SIGTERM alone.
"""

from __future__ import annotations

import asyncio
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Stop:
    """The first SIGINT or SIGTERM; ``on_request`` acts on it (it may be set later: see ``signum``)."""

    signum: int | None = None
    on_request: Callable[[int], None] | None = None

    def request(self, signum: int) -> bool:
        """The first signal: act on it (True); any later one: nothing (False)."""
        if self.signum is not None:
            return False
        self.signum = signum
        if self.on_request is not None:
            self.on_request(signum)
        return True


def handle_stop_signals(stop: Stop, command: str) -> Callable[[], None]:
    """Turn SIGTERM (and SIGINT, unless ignored) on the running loop into ``stop.request``; a
    later signal is only answered with a line on stderr.

    Returns what takes the handlers off the loop. A signal after that is still only recorded in
    ``stop`` (by a plain handler; ``on_request`` no longer runs: its loop is ending), never the
    default death: the launcher writes its tables and report after its loop, and a SIGTERM then
    killed it half-way (exit -15, a chaos run's); it now finishes and exits ``128 + signum``.
    """
    loop = asyncio.get_running_loop()

    def on_signal(signum: int) -> None:
        if not stop.request(signum):
            print(
                f"swarmsense {command}: already stopping: the drones land where they are "
                "(swarmsense land-all --emergency --yes cuts the motors)",
                file=sys.stderr,
                flush=True,
            )

    signals = [signal.SIGTERM]
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signals.append(signal.SIGINT)
    for signum in signals:
        loop.add_signal_handler(signum, on_signal, signum)

    def remove() -> None:
        stop.on_request = None
        for signum in signals:
            loop.remove_signal_handler(signum)
            signal.signal(signum, lambda received, _frame: on_signal(received))

    return remove
