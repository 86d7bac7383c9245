"""Choice methods as plug-ins: how the swarm picks one plan per agent.

EPOS is one answer to the problem the testbed poses (each agent's candidate plans in, one
selection per agent out, against the mission's requirements); a researcher's method is another.
A method is an object with:

* ``name`` (what ``[choice] method`` and ``--method`` say), ``summary`` (one line for
  ``swarmsense methods``), ``kind``: ``"decentralised"`` (the algorithm is the agents' own,
  message by message, as EPOS is; whether it runs over the mesh here is ``tune``'s, below) or
  ``"central"`` (run once, over every agent's plans: a baseline or a yardstick);
* ``choose(problem) -> Chosen``: the selections of each iteration (the last row is the choice; a
  central method has one row) and what it wants ``results.json: choice`` to say;
* for a method of the EPOS family only, ``tune(params) -> EposParams``: the parameters it runs
  EPOS's state machine with (greedy: beta 1). Such a method runs in the agent processes over the
  mesh too (``launch --method``). So does the built-in ``cohda`` (``protocol = "cohda"``: its own
  step protocol, ``agents.cohda_bus``); any other method runs in ``plan`` and ``experiment`` only
  (a plug-in protocol over the mesh is not an API yet).

Methods are found through the ``swarmsense.methods`` entry points (the built-ins are registered
there by this project's ``pyproject.toml``), so an outside package adds one by declaring its own:
``[project.entry-points."swarmsense.methods"] mine = "my_package:MyMethod"``; the entry may name
a class (made with no arguments) or an instance. ``examples/plugin/`` is such a package.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from swarmsense.agents import plugins
from swarmsense.agents.costs import local_costs, make_global_cost
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import EposRun, series

ENTRY_POINTS = "swarmsense.methods"
DEFAULT = "epos"


class MethodError(ValueError):
    """A method that is not installed, or options it does not take; ``str()`` is one line."""


@dataclass(frozen=True)
class ChoiceProblem:
    """What every method gets: the members, each one's plans and their scores, the target."""

    members: list[int]
    plans: Sequence[np.ndarray]
    """Per member, its (M, D) plans (hover seconds per cell)."""
    scores: Sequence[np.ndarray]
    """Per member, each plan's local cost input (its energy, J)."""
    target: np.ndarray
    params: EposParams
    seed: int
    options: Mapping[str, Any] = field(default_factory=dict)
    """The method's own parameters (``[choice.options]``)."""


@dataclass
class Chosen:
    """A method's answer: its series (as EPOS logs them) and what it says of itself."""

    run: EposRun
    info: dict[str, Any] = field(default_factory=dict)


class ChoiceMethod(Protocol):
    name: str
    summary: str
    kind: Literal["decentralised", "central"]

    def choose(self, problem: ChoiceProblem) -> Chosen: ...


def installed() -> dict[str, ChoiceMethod]:
    """Every method the environment has, by name (the entry points of ``ENTRY_POINTS``)."""
    return plugins.load_all(ENTRY_POINTS)


def names() -> list[str]:
    """The installed methods' names, without loading them (a mission file is checked against it)."""
    return plugins.names(ENTRY_POINTS)


def method(name: str) -> ChoiceMethod:
    """The installed method ``name`` (``MethodError`` naming the installed ones if there is none)."""
    found = plugins.load(ENTRY_POINTS, name)
    if found is None:
        raise MethodError(f"no choice method {name!r} is installed (installed: {', '.join(names()) or 'none'})")
    return found


MESH_PROTOCOLS = ("epos", "cohda")
"""What the agent processes can run over the mesh: EPOS's tree (any method with ``tune``), COHDA's steps."""


def mesh_protocol(name: str) -> str:
    """Which of ``MESH_PROTOCOLS`` the agents run method ``name`` with (``MethodError`` if none)."""
    if name == DEFAULT:  # (an agent's start looks at no entry point for the default)
        return "epos"
    found = method(name)
    protocol = "epos" if hasattr(found, "tune") else getattr(found, "protocol", None)
    if protocol not in MESH_PROTOCOLS:
        raise MethodError(
            f"choice method {name!r} runs in `swarmsense plan` and `experiment` only: over the mesh the agents "
            "run the EPOS family (a method with tune()) and cohda"
        )
    return str(protocol)


def mesh_params(params: EposParams, name: str) -> EposParams:
    """The EPOS parameters the agent processes run method ``name`` with over the mesh (COHDA: as
    given, for its local costs only); ``MethodError`` for a method that does not run there."""
    if name == DEFAULT:
        return params
    tune = getattr(method(name), "tune", None)
    if tune is None:
        mesh_protocol(name)  # (``MethodError`` unless it is COHDA's)
        return params
    tuned: EposParams = tune(params)
    return tuned


def central_run(problem: ChoiceProblem, selection: Sequence[int]) -> EposRun:
    """The one-row series of a central method's selection: its global response and costs as
    EPOS would log them (so the run folder, the report and the comparisons read it alike)."""
    selections = np.asarray([selection], dtype=np.int64)
    response = sum((p[k] for p, k in zip(problem.plans, selection, strict=True)), np.zeros(problem.target.size))
    scores = [local_costs(problem.params.local_cost, s) for s in problem.scores]
    local = np.array([[float(c[k]) for c, k in zip(scores, selection, strict=True)]])
    p = problem.params
    cost = make_global_cost(p.global_cost, problem.target, p.scaling, p.java_compat)
    return series(selections, local, np.asarray([response]), cost, p)


def option(problem: ChoiceProblem, name: str, default: float, low: float, high: float) -> float:
    """A number among the method's options, checked (``MethodError`` naming ``choice.options.<name>``)."""
    value = problem.options.get(name, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
        raise MethodError(f"choice.options.{name}: {value!r} is not a number from {low:g} to {high:g}")
    return float(value)


def unknown_options(problem: ChoiceProblem, known: set[str]) -> None:
    """``MethodError`` for an option the method does not take (a typo must not pass silently)."""
    extra = sorted(set(problem.options) - known)
    if extra:
        takes = ", ".join(sorted(known)) or "none"
        raise MethodError(f"choice.options.{extra[0]}: not an option of this method (it takes: {takes})")
