"""COHDA (Hinrichs, Lehnhoff, Sonnenschein 2013): a second decentralised heuristic for choosing one
plan per agent against a global target, as a sans-IO state machine.

Each agent keeps what it has heard of the others' choices (``known``: agent -> ``Heard``, the
plan's index, a counter rising with each change of mind, and the plan itself: its hover seconds
per cell and its energy, since an agent knows no other agent's plan set) and the best
complete-so-far selection it has seen (``best``, with the agent that found it). A message carries
both. COHDA's three moves: *perceive* (merge what the messages of a step say that is newer, and
keep the best of the ``best`` s: one covering more agents wins, then the lower objective, then the
lower finder), *decide* (choose its own plan as the one that makes its known selection best, and
adopt that selection as its ``best`` if it beats it) and *act* (tell its neighbours, in one
message, if anything it knows changed). When no agent has anything to tell, every agent holds the
same ``best``, and its own plan in it is its choice.

The objective is the swarm's shortfall (``sum max(0, target - sensed)``: the paper's
inefficiency, unnormalised), then energy: sensing first, then the least energy for it.

``CohdaStepper`` runs an agent in synchronous steps (COHDA's own evaluation model): at step ``s``
an agent sends its neighbours the one message it made at ``s`` (or none) and waits for theirs of
step ``s`` before it makes its own of ``s + 1``. Whatever the network reorders, each agent reads
the same messages in the same order (by sender), so the mesh gives the selections
of the one-process run (``run_cohda``) exactly. Each publication also carries the latest step at
which the sender knows anyone had something to say; once that is more than the graph's diameter
steps old, every agent knows the swarm fell silent, and all of them stop at the same step.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

MAX_STEPS = 10_000
"""Steps at most (a bound: COHDA falls silent long before, ~20 steps on the paper's mission)."""


class StepError(ValueError):
    """A step publication this agent cannot take (not a neighbour, a step it has, or a stale one)."""


@dataclass(frozen=True)
class Heard:
    """One agent's choice as known: its plan's index, the counter, the plan's seconds and energy."""

    plan: int
    counter: int
    hover: np.ndarray
    energy: float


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
    known: tuple[tuple[int, Heard], ...]
    best: Best


@dataclass
class CohdaAgent:
    """One agent: its plans (hover seconds per cell), their energy, the target, what it knows."""

    agent: int
    plans: np.ndarray
    energy: np.ndarray
    target: np.ndarray
    neighbours: list[int]
    known: dict[int, Heard] = field(default_factory=dict)
    best: Best | None = None

    def objective(self, others: dict[int, Heard], plan: int) -> tuple[float, float]:
        """Shortfall, then energy, of ``others``' known plans with this agent's ``plan``."""
        sensed = np.zeros(self.target.size)
        energy = 0.0
        for agent in sorted({*others, self.agent}):
            if agent == self.agent:
                hover, cost = self.plans[plan], float(self.energy[plan])
            else:
                hover, cost = others[agent].hover, others[agent].energy
            sensed += hover
            energy += cost
        return round(float(np.maximum(0.0, self.target - sensed).sum()), 9), energy

    def start(self) -> Message:
        """The first move: the agent's best plan alone."""
        message = self._decide()
        assert message is not None
        return message

    def on_messages(self, messages: Sequence[Message]) -> Message | None:
        """Merge what a step's ``messages`` say (in their order), decide once; the message for the
        neighbours (None: nothing changed)."""
        changed = False
        for message in messages:
            for agent, heard in message.known:
                if agent != self.agent and (agent not in self.known or self.known[agent].counter < heard.counter):
                    self.known[agent] = heard
                    changed = True
            if message.best.beats(self.best):
                self.best, changed = message.best, True
        return self._decide(force=changed)

    def _decide(self, force: bool = True) -> Message | None:
        others = {a: h for a, h in self.known.items() if a != self.agent}
        scores = [self.objective(others, k) for k in range(len(self.plans))]
        choice = int(min(range(len(scores)), key=lambda k: (scores[k], k)))
        mine = self.known.get(self.agent)
        view = {a: h.plan for a, h in others.items()}
        candidate = Best(tuple(sorted({**view, self.agent: choice}.items())), scores[choice], self.agent)
        if candidate.beats(self.best):
            self.best, force = candidate, True
        assert self.best is not None
        own = dict(self.best.selection).get(self.agent, choice)  # (the agent's plan is its part of the best)
        if mine is None or mine.plan != own:
            counter = mine.counter + 1 if mine else 0
            self.known[self.agent] = Heard(own, counter, self.plans[own], float(self.energy[own]))
            force = True
        return Message(self.agent, tuple(sorted(self.known.items())), self.best) if force else None

    @property
    def selected(self) -> int:
        """The agent's plan: its part of its best selection."""
        return self.known[self.agent].plan


@dataclass(frozen=True)
class Publication:
    """What an agent sends all its neighbours at a step: its message (None: nothing changed) and the
    latest step at which it knows anyone had something to say."""

    step: int
    sender: int
    message: Message | None
    latest: int


@dataclass
class CohdaStepper:
    """A ``CohdaAgent`` in synchronous steps; ``diameter`` is the graph's (every agent computes it)."""

    cohda: CohdaAgent
    diameter: int
    members: frozenset[int] = frozenset()
    """Every agent of the round: a message naming anyone else is refused."""
    max_steps: int = MAX_STEPS
    step: int = 0
    latest: int = -1
    done: bool = False
    choices: list[int] = field(default_factory=list)
    """The agent's own plan after each step (the series a run records)."""
    _heard: dict[int, dict[int, Publication]] = field(default_factory=dict)

    @property
    def agent(self) -> int:
        return self.cohda.agent

    @property
    def plans(self) -> np.ndarray:
        return self.cohda.plans

    @property
    def selected(self) -> int:
        return self.cohda.selected

    @property
    def iteration(self) -> int:
        return self.step

    def start(self) -> list[Publication]:
        """Step 0's publication (and any later ones an agent without neighbours makes at once)."""
        return self._publish(self.cohda.start())

    def receive(self, publication: Publication) -> list[Publication]:
        """Take a neighbour's publication; this agent's next ones, once a step has all of them."""
        if publication.sender not in self.cohda.neighbours:
            raise StepError(f"agent {self.agent}: {publication.sender} is not a neighbour")
        if self.done or publication.step < self.step:
            raise StepError(f"agent {self.agent}: step {publication.step} is over (now at {self.step})")
        if publication.step > self.step + 1:  # (a neighbour's step s + 1 needs this agent's step s)
            raise StepError(
                f"agent {self.agent}: step {publication.step} is ahead of any neighbour (now at {self.step})"
            )
        if publication.latest > publication.step:  # (a later busy step would keep every agent going)
            raise StepError(f"agent {self.agent}: step {publication.step} says step {publication.latest} was busy")
        if publication.message is not None:
            self._check(publication.message)
        waiting = self._heard.setdefault(publication.step, {})
        if publication.sender in waiting:
            raise StepError(f"agent {self.agent}: a second step {publication.step} from {publication.sender}")
        waiting[publication.sender] = publication
        return self._advance()

    def _check(self, message: Message) -> None:
        """A message must name members only, each once, and this agent's plans as it has them: a
        forged "best" covering strangers would win every comparison, and one naming a plan this
        agent lacks would make it choose a plan that is not there."""
        chosen = [a for a, _ in message.best.selection]
        named = chosen + [a for a, _ in message.known]
        if not set(named) <= self.members or len(set(chosen)) != len(chosen):
            raise StepError(f"agent {self.agent}: a message names an agent twice or one not of the round")
        own = dict(message.best.selection).get(self.agent)
        if own is not None and not 0 <= own < len(self.cohda.plans):
            raise StepError(f"agent {self.agent}: a best selection gives it plan {own}, which it does not have")

    def waiting_for(self) -> list[int]:
        heard = self._heard.get(self.step, {})
        return [n for n in self.cohda.neighbours if n not in heard]

    def _advance(self) -> list[Publication]:
        out: list[Publication] = []
        while not self.done and not self.waiting_for():
            heard = self._heard.pop(self.step, {})
            said = [heard[s].message for s in sorted(heard)]
            made = self.cohda.on_messages([m for m in said if m is not None])
            self.latest = max([self.latest, *(p.latest for p in heard.values())])
            self.step += 1
            out += self._publish(made)
        return out

    def _publish(self, made: Message | None) -> list[Publication]:
        if made is not None:
            self.latest = self.step
        self.choices.append(self.cohda.selected)
        self.done = self.step >= self.latest + self.diameter + 1 or self.step >= self.max_steps
        if self.done:
            return []  # (every agent stops at this step: nobody waits for its publication)
        publication = Publication(self.step, self.agent, made, self.latest)
        return [publication] if self.cohda.neighbours else [publication, *self._advance()]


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


def diameter(graph: dict[int, list[int]]) -> int:
    """The longest shortest path (breadth first from every agent; the graph is connected)."""
    longest = 0
    for source in graph:
        depth = {source: 0}
        queue = deque([source])
        while queue:
            here = queue.popleft()
            for there in graph[here]:
                if there not in depth:
                    depth[there] = depth[here] + 1
                    queue.append(there)
        longest = max(longest, *depth.values())
    return longest


def cohda_steppers(
    members: Sequence[int], hosted: dict[int, tuple[np.ndarray, np.ndarray]], target: np.ndarray, seed: int,
    max_steps: int = MAX_STEPS,
) -> list[CohdaStepper]:  # fmt: skip
    """The steppers of ``hosted`` (id -> (plans, energy)) in a round of ``members`` (the graph is
    seeded by ``seed`` and the members, so every process builds the same one)."""
    graph = small_world(sorted(members), seed)
    reach, everyone = diameter(graph), frozenset(members)
    return [
        CohdaStepper(CohdaAgent(m, np.asarray(p), np.asarray(e), target, graph[m]), reach, everyone, max_steps)
        for m, (p, e) in sorted(hosted.items())
    ]


@dataclass
class CohdaRun:
    selection: list[int]
    """Each member's plan in the end (``members``' order)."""
    steps: list[list[int]]
    """Each step's own choice of every member."""
    messages: int
    """COHDA messages delivered (one to each neighbour)."""
    agreed: bool
    """Whether every agent ended holding the same best selection (COHDA's convergence)."""


def run_cohda(
    plans: Sequence[np.ndarray], energy: Sequence[np.ndarray], target: np.ndarray, members: Sequence[int],
    seed: int, max_steps: int = MAX_STEPS,
) -> CohdaRun:  # fmt: skip
    """COHDA in one process: the steppers, each publication handed to the sender's neighbours."""
    hosted = {m: (np.asarray(p), np.asarray(e)) for m, p, e in zip(members, plans, energy, strict=True)}
    steppers = {s.agent: s for s in cohda_steppers(list(members), hosted, target, seed, max_steps)}
    queue = deque(p for s in steppers.values() for p in s.start())
    messages = 0
    while queue:
        publication = queue.popleft()
        for to in steppers[publication.sender].cohda.neighbours:
            messages += publication.message is not None
            queue.extend(steppers[to].receive(publication))
    bests = {s.cohda.best for s in steppers.values()}
    selection = [steppers[m].selected for m in members]
    steps = [list(row) for row in zip(*(steppers[m].choices for m in members), strict=True)]
    return CohdaRun(selection, steps, messages, len(bests) == 1 and all(s.done for s in steppers.values()))
