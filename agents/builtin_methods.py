"""The choice methods this project ships (registered as ``swarmsense.methods`` entry points).

* ``epos``: I-EPOS, Java-exact, the default (the mission's ``[epos]`` table, its beta included);
* ``greedy``: EPOS with beta = 1, each agent minding its own energy only (the demo's second case);
* ``epos-shortfall``: EPOS whose global cost is the seconds the requirement lacks (``SHORTFALL``,
  the paper's inefficiency) rather than RSS, which also counts sensing beyond a cell's need;
* ``cohda``: COHDA (``agents.cohda``), the classic second decentralised heuristic, against the
  shortfall then energy; in one process here, over the mesh in the agent processes
  (``agents.cohda_bus``: the same steps, the same selections);
* ``random``: each agent one plan drawn uniformly from its own seeded generator, the floor any
  method must clear;
* ``optimum``: the exact least-shortfall, then least-energy selection (``agents.optimum``),
  central, with a time limit (``[choice.options] time_limit_s``, default 60).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from swarmsense.agents.choice import ChoiceProblem, Chosen, central_run, option, unknown_options
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import run_epos


class Epos:
    name = "epos"
    kind = "decentralised"
    summary = "I-EPOS, Java-exact: a tree of agents refines the swarm's choice in iterations (the default)"

    def tune(self, params: EposParams) -> EposParams:
        """The parameters the agents run (the mission's ``[epos]``, as given)."""
        return params

    def choose(self, problem: ChoiceProblem) -> Chosen:
        unknown_options(problem, set())
        params = self.tune(problem.params)
        return Chosen(run_epos(problem.plans, problem.scores, params, target=problem.target, members=problem.members))


class Greedy(Epos):
    name = "greedy"
    summary = "EPOS with beta = 1: each agent minds its own energy, not the swarm's sensing"

    def tune(self, params: EposParams) -> EposParams:
        return dataclasses.replace(params, beta=1.0)


class Shortfall(Epos):
    name = "epos-shortfall"
    summary = "EPOS against the sensing the requirement lacks (the paper's inefficiency) instead of RSS"

    def tune(self, params: EposParams) -> EposParams:
        return dataclasses.replace(params, global_cost="SHORTFALL")


class Cohda:
    name = "cohda"
    kind = "decentralised"
    protocol = "cohda"
    summary = "COHDA (Hinrichs et al. 2013): agents gossip choices and keep the best selection seen"

    def choose(self, problem: ChoiceProblem) -> Chosen:
        from swarmsense.agents.cohda import run_cohda

        unknown_options(problem, set())
        started = time.perf_counter()
        done = run_cohda(problem.plans, problem.scores, problem.target, problem.members, problem.seed)
        run = central_run(problem, done.selection)
        run.seconds, run.messages = time.perf_counter() - started, done.messages
        return Chosen(run, {"steps": len(done.steps), "messages": done.messages, "agreed": done.agreed})


class Random:
    name = "random"
    kind = "central"
    summary = "one plan per agent drawn uniformly (each agent its own seeded draw): the floor"

    def choose(self, problem: ChoiceProblem) -> Chosen:
        unknown_options(problem, set())
        selection = [
            int(np.random.default_rng(np.random.SeedSequence([problem.seed, member, 0xC401])).integers(len(plans)))
            for member, plans in zip(problem.members, problem.plans, strict=True)
        ]
        return Chosen(central_run(problem, selection))


class Optimum:
    name = "optimum"
    kind = "central"
    summary = "the exact least-shortfall, then least-energy selection (HiGHS), for small missions"

    def choose(self, problem: ChoiceProblem) -> Chosen:
        from swarmsense.agents.optimum import solve_optimum

        unknown_options(problem, {"time_limit_s"})
        limit = option(problem, "time_limit_s", 60.0, 1.0, 86400.0)
        started = time.perf_counter()
        found = solve_optimum(problem.plans, problem.scores, problem.target, limit)
        run = central_run(problem, found.selection)
        run.seconds = time.perf_counter() - started
        return Chosen(run, found.info)
