"""One EPOS run as data: build the agents of a run, and collect what every iteration gave.

This is the glue both buses share: ``build_agents`` makes the agents (tree, generators,
local costs) and ``collect`` turns their histories into the per-iteration series the Java
EPOS logs (global cost, selections, local cost, unfairness, complex cost, response).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from swarmsense.agents.agent import EposAgent
from swarmsense.agents.costs import GlobalCost, local_costs, lsum, make_global_cost, unfairness
from swarmsense.agents.javarandom import agent_generators
from swarmsense.agents.memory_bus import MemoryBus
from swarmsense.agents.params import EposParams
from swarmsense.agents.tree import build_tree


@dataclass
class EposRun:
    """Per-iteration results of one run (rows = iterations, columns = agents or dims)."""

    params: EposParams
    selections: np.ndarray
    global_response: np.ndarray
    global_cost: np.ndarray
    local_cost: np.ndarray
    unfairness: np.ndarray
    complex_cost: np.ndarray
    seconds: float = 0.0
    messages: int = 0

    @property
    def terminal_iteration(self) -> int:
        """1 + the last iteration at which the global cost strictly decreased."""
        last = 0
        for t in range(1, len(self.global_cost)):
            if self.global_cost[t] < self.global_cost[t - 1]:
                last = t
        return last + 1

    @property
    def final_selection(self) -> list[int]:
        return [int(v) for v in self.selections[-1]]


def build_agents(
    plans: Sequence[np.ndarray],
    scores: Sequence[np.ndarray],
    params: EposParams,
    target: np.ndarray | None = None,
    members: Sequence[int] | None = None,
    experiment_seed: int = 0,
) -> tuple[list[EposAgent], GlobalCost]:
    """Agents for plan sets ``plans[k]`` (``(M_k, D)``) with plan scores ``scores[k]``.

    ``members`` are the agent ids (default ``0..N-1``); the EPOS index of an agent is its
    rank among them, which decides its tie-breaking generator as in Java.
    """
    count = len(plans)
    ids = list(range(count)) if members is None else sorted(members)
    if len(ids) != count:
        raise ValueError("one plan set per member is needed")
    hosted = {m: (plans[k], scores[k]) for k, m in enumerate(ids)}
    return build_hosted_agents(ids, hosted, params, target, experiment_seed)


def build_hosted_agents(
    members: Sequence[int],
    hosted: Mapping[int, tuple[np.ndarray, np.ndarray]],
    params: EposParams,
    target: np.ndarray | None = None,
    experiment_seed: int = 0,
) -> tuple[list[EposAgent], GlobalCost]:
    """The agents of ``hosted`` (id -> (plans, scores)) as members of a round of ``members``.

    Each process of the mesh builds only its own agents, yet every agent gets the tree
    position and the tie-breaking generator it has in the one-process run: that is what
    makes the buses agree bit for bit. Agents come back in EPOS index order.
    """
    ids = sorted(members)
    if len(set(ids)) != len(ids):
        raise ValueError("members must be distinct")
    strangers = sorted(set(hosted) - set(ids))
    if strangers:
        raise ValueError(f"agents {strangers} are not members")
    cost = make_global_cost(params.global_cost, target, params.scaling, params.java_compat)
    tree = build_tree(ids, params.num_children)
    last = max((ids.index(m) for m in hosted), default=-1)
    rngs = agent_generators(last + 1, experiment_seed)
    agents = []
    for index, agent_id in enumerate(ids):
        if agent_id not in hosted:
            continue
        plans, scores = hosted[agent_id]
        agents.append(
            EposAgent(
                node=tree[agent_id],
                plans=plans,
                plan_costs=local_costs(params.local_cost, scores),
                params=params,
                cost=cost,
                rng=rngs[index],
            )
        )
    return agents, cost


def collect(agents: Sequence[EposAgent], cost: GlobalCost, params: EposParams) -> EposRun:
    """Turn finished agents' histories into the per-iteration series (agents in index order)."""
    root = next(a for a in agents if a.node.is_root)
    iterations = len(root.history)
    selections = np.array([[a.history[t].selected for a in agents] for t in range(iterations)], dtype=np.int64)
    local = np.array([[a.history[t].local_cost for a in agents] for t in range(iterations)])
    responses = np.array([rec.global_response for rec in root.history])
    return series(selections, local, responses, cost, params)


def series(
    selections: np.ndarray, local: np.ndarray, responses: np.ndarray, cost: GlobalCost, params: EposParams
) -> EposRun:
    """The run's series from per-iteration selections and local costs (iterations x agents) and
    global responses (iterations x dims), wherever they were recorded (one process or many)."""
    iterations = len(responses)
    global_cost = cost.batch(responses.T) if iterations else np.zeros(0)
    n = float(selections.shape[1])
    local_sum = lsum(local.T)
    local_sq = lsum((local * local).T)
    local_mean = local_sum / n
    spread = unfairness(local_sum, local_sq, n)
    a, b = params.alpha, params.beta
    complex_cost = (1 - a - b) * global_cost + a * spread + b * local_mean
    return EposRun(params, selections, responses, global_cost, local_mean, spread, complex_cost)


def run_epos(
    plans: Sequence[np.ndarray],
    scores: Sequence[np.ndarray],
    params: EposParams,
    target: np.ndarray | None = None,
    members: Sequence[int] | None = None,
    on_iteration: Callable[[int], None] | None = None,
) -> EposRun:
    """Run EPOS in-process on the in-memory bus and return its per-iteration results."""
    agents, cost = build_agents(plans, scores, params, target, members)
    started = time.perf_counter()
    messages = MemoryBus(agents).run(on_iteration)
    seconds = time.perf_counter() - started
    result = collect(agents, cost, params)
    result.seconds = seconds
    result.messages = messages
    return result
