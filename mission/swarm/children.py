"""The processes ``launch`` starts, and how they end with it however it ends.

Each is started in a session of its own, so that a Ctrl-C in the terminal reaches the launcher
alone, which stops them in order (the agents land their drones and end, then the emulator
ends); and each asks the kernel for SIGTERM should the launcher die without doing so (even by
SIGKILL): an agent then still lands its drones. Linux's ``prctl(PR_SET_PDEATHSIG)``; elsewhere,
and for a process that nobody started so, nothing.
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Any

PARENT_ENV = "SWARMSENSE_PARENT"
"""Set by ``launch`` for the processes it starts: the pid they must not outlive."""
PR_SET_PDEATHSIG = 1


def child_options() -> dict[str, Any]:
    """``subprocess``/``asyncio`` keyword arguments for a process ``launch`` starts."""
    return {"start_new_session": True, "env": {**os.environ, PARENT_ENV: str(os.getpid())}}


def die_with_parent() -> None:
    """Called first thing by ``swarmsense agent`` and ``swarmsense emulate``: SIGTERM when the
    launcher that started this process dies."""
    parent = os.environ.get(PARENT_ENV)
    if parent is None or not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != parent:  # it died before the prctl: that signal will never come
        os.kill(os.getpid(), signal.SIGTERM)
