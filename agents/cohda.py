"""COHDA (Hinrichs, Lehnhoff, Sonnenschein 2013): a second decentralised heuristic for choosing one
plan per agent against a global target, as a sans-IO state machine.

Each agent keeps what it has heard of the others' choices (``known``: agent -> (plan, counter),
the counter rising with each change of mind) and the best complete-so-far selection it has seen
(``best``, with the agent that found it). A message carries both. On a message an agent merges what
is newer, keeps the better of the two ``best`` (one covering more agents wins; then the lower
objective; then the lower finder), chooses its own plan as the one that makes its known selection
best, adopts that selection as its ``best`` if it beats it, and tells its neighbours if anything it
knows changed. The run ends when no agent has anything to tell: every agent then holds the same
``best``, and its own plan in it is its choice.

The objective is the swarm's shortfall (``sum max(0, target - sensed)``: the paper's
inefficiency, unnormalised), then energy: sensing first, then the least energy for it. The state
machine does no I/O; ``run_cohda`` drives agents over a seeded small-world graph in synchronous
steps, in one process (a mesh bus can drive the same class).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

Choice = tuple[int, int]
"""(plan index, counter) of one agent, as known."""


@dataclass(frozen=True)
class Best:
    """A selection (agent -> plan), its objective and the agent that found it."""

    selection: tuple[tuple[int, int], ...]
    objective: tuple[float, float]
    finder: int

    def beats(self, other: Best | None) -> bool:
        """More agents covered wins, then the lower objective, then the lower finder."""
        return other is None or self._rank() < other._rank()

    def _rank(self) -> tuple[int, tuple[float, float], int]:
        return -len(self.selection), self.objective, self.finder


@dataclass(frozen=True)
class Message:
    sender: int
    known: tuple[tuple[int, Choice], ...]
    best: Best


@dataclass
class CohdaAgent:
    """One agent: its plans (hover seconds per cell), their energy, the target, what it knows."""

    agent: int
    plans: np.ndarray
    energy: np.ndarray
    target: np.ndarray
    neighbours: list[int]
    known: dict[int, Choice] = field(default_factory=dict)
    best: Best | None = None
    others: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """The other agents' plans and energies, as the messages say what they chose (see ``run_cohda``)."""

    def objective(self, selection: dict[int, int]) -> tuple[float, float]:
        sensed = np.zeros(self.target.size)
        energy = 0.0
        for agent, plan in sorted(selection.items()):
            hover, cost = (self.plans, self.energy) if agent == self.agent else self.others[agent]
            sensed += hover[plan]
            energy += float(cost[plan])
        return round(float(np.maximum(0.0, self.target - sensed).sum()), 9), energy

    def start(self) -> list[tuple[int, Message]]:
        """The first move: the agent's best plan alone, told to its neighbours."""
        return self._decide()

    def on_message(self, message: Message) -> list[tuple[int, Message]]:
        """Merge what ``message`` says; the messages to send (none: nothing changed)."""
        changed = False
        for agent, (plan, counter) in message.known:
            if agent not in self.known or self.known[agent][1] < counter:
                self.known[agent] = (plan, counter)
                changed = True
        if message.best.beats(self.best):
            self.best, changed = message.best, True
        return self._decide(force=changed)

    def _decide(self, force: bool = True) -> list[tuple[int, Message]]:
        view = {a: p for a, (p, _) in self.known.items() if a != self.agent}
        scores = [self.objective({**view, self.agent: k}) for k in range(len(self.plans))]
        choice = int(min(range(len(scores)), key=lambda k: (scores[k], k)))
        mine = self.known.get(self.agent)
        candidate = Best(tuple(sorted({**view, self.agent: choice}.items())), scores[choice], self.agent)
        if candidate.beats(self.best):
            self.best, force = candidate, True
        assert self.best is not None
        own = dict(self.best.selection).get(self.agent, choice)  # (the agent's plan is its part of the best)
        if mine is None or mine[0] != own:
            self.known[self.agent] = (own, (mine[1] + 1) if mine else 0)
            force = True
        if not force:
            return []
        message = Message(self.agent, tuple(sorted(self.known.items())), self.best)
        return [(n, message) for n in self.neighbours]


def small_world(members: Sequence[int], seed: int, extra: int = 1) -> dict[int, list[int]]:
    """A ring over ``members`` plus ``extra`` seeded shortcuts per agent (both ways)."""
    n = len(members)
    links: dict[int, set[int]] = {m: set() for m in members}
    for i, m in enumerate(members):
        if n > 1:
            links[m] |= {members[(i + 1) % n], members[(i - 1) % n]}
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC0DA]))
    for m in members:
        for _ in range(extra if n > 3 else 0):
            other = members[int(rng.integers(n))]
            if other != m:
                links[m].add(other)
                links[other].add(m)
    return {m: sorted(links[m] - {m}) for m in members}


@dataclass
class CohdaRun:
    selection: list[int]
    """Each member's plan in the best selection (``members``' order)."""
    steps: list[list[int]]
    """Each step's own choice of every member."""
    messages: int
    agreed: bool
    """Whether every agent ended holding the same best selection (COHDA's convergence)."""


def run_cohda(
    plans: Sequence[np.ndarray], energy: Sequence[np.ndarray], target: np.ndarray, members: Sequence[int],
    seed: int, max_steps: int = 10_000,
) -> CohdaRun:  # fmt: skip
    """COHDA in synchronous steps over a seeded small-world graph (``max_steps`` at most)."""
    graph = small_world(list(members), seed)
    agents = {
        m: CohdaAgent(m, np.asarray(p), np.asarray(e), target, graph[m])
        for m, p, e in zip(members, plans, energy, strict=True)
    }
    for agent in agents.values():
        agent.others = {m: (a.plans, a.energy) for m, a in agents.items() if m != agent.agent}
    outbox = [msg for m in members for msg in agents[m].start()]
    steps: list[list[int]] = []
    sent = len(outbox)
    for _ in range(max_steps):
        if not outbox:
            break
        inbox, outbox = outbox, []
        for to, message in sorted(inbox, key=lambda item: (item[0], item[1].sender)):
            outbox += agents[to].on_message(message)
        sent += len(outbox)
        steps.append([agents[m].known.get(m, (0, 0))[0] for m in members])
    bests = {a.best for a in agents.values()}
    first = agents[members[0]].best
    final = dict(first.selection) if first is not None else {}
    selection = [final.get(m, agents[m].known.get(m, (0, 0))[0]) for m in members]
    return CohdaRun(selection, steps or [selection], sent, len(bests) == 1 and not outbox)
