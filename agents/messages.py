"""The two EPOS messages. Plain immutable values: the buses carry them, the agent reads them.

Arrays inside messages are never mutated after construction (the agent always builds new
arrays), so an in-memory bus may pass them by reference. NamedTuples, not frozen
dataclasses: a run of 1,000 agents makes 80,000 of them and construction cost shows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Up(NamedTuple):
    """Child -> parent after the child chose: its subtree's response and local-cost sums."""

    iteration: int
    sender: int
    response: np.ndarray
    cost_sum: float
    cost_sum_sq: float
    subtree_size: int


class Down(NamedTuple):
    """Parent -> child: the global response and sums, the agent count, and the approval."""

    iteration: int
    sender: int
    response: np.ndarray
    cost_sum: float
    cost_sum_sq: float
    num_agents: int
    approved: bool


Message = Up | Down


class Send(NamedTuple):
    """An instruction to the bus: deliver ``message`` to agent ``to``."""

    to: int
    message: Message
