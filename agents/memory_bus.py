"""The in-memory bus: delivers the agents' messages directly, in one process.

It is the fast, exact way to run EPOS (``swarmsense epos``, ``swarmsense plan``, sweeps,
thousands of agents). FIFO delivery; the result does not depend on the order because each
agent buffers its children's UPs and processes them in child order.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable

from swarmsense.agents.agent import EposAgent
from swarmsense.agents.messages import Send


class MemoryBus:
    """Runs a set of agents to completion by delivering their ``Send``s in FIFO order."""

    def __init__(self, agents: Iterable[EposAgent]) -> None:
        self.agents = {a.agent: a for a in agents}
        self.delivered = 0

    def run(self, on_iteration: Callable[[int], None] | None = None) -> int:
        """Start every agent and deliver until no message is left; returns the message count.

        ``on_iteration(t)`` is called when the root finishes iteration ``t`` (progress bars).
        """
        queue: deque[Send] = deque()
        for agent in self.agents.values():
            queue.extend(agent.start())
        agents = self.agents
        root = next(a for a in agents.values() if a.node.is_root)
        reported = 0
        delivered = 0
        while queue:
            send = queue.popleft()
            queue.extend(agents[send.to].receive(send.message))
            delivered += 1
            if on_iteration is not None and len(root.history) > reported:
                reported = len(root.history)
                on_iteration(reported - 1)
        self.delivered += delivered
        unfinished = [a.agent for a in agents.values() if not a.done]
        if unfinished:
            raise RuntimeError(f"EPOS stalled: agents {unfinished[:10]} did not finish")
        return delivered
