"""The final EPOS round's series from the agents' records, a member's missing iterations filled in.

On one machine every agent's ``records.jsonl`` is on disk whole. A recording holds only what its
records feed put on the mesh, in batches about once a second: an agent frozen right after its
round (chaos seed 5069: 6 ms after ``done``, every iteration of it still in its next batch) leaves
a recording in which a member of the final round recorded none of its iterations, although the
round completed and the member published its selection (``drone/<id>/plan``, written back as its
``selection.json``). The round is still known, and this fills it in, saying how:

* ``global response``: the root records the global response of every iteration, the sum of every
  member's selected plan; with one member missing at an iteration, the remainder is that member's
  plan, found among its plans (within ``MATCH_TOLERANCE``) and exact;
* ``published selection``: otherwise (the root is the one missing, or two members are, or its
  plans of the round did not arrive) the member's final selection stands for its missing
  iterations, the final one exact and the earlier ones a guess; where the root's records are the
  ones lost, each global response is the sum of the selected plans.

``results.json: epos.filled_in`` says what was filled and how (empty where nothing was).

A member with neither is a hole this cannot fill: ``IncompleteRun`` names it.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarmsense.agents.costs import local_costs
from swarmsense.mission.model.plans import Plan

MATCH_TOLERANCE = 1e-6
"""Hover seconds a remainder may differ from the plan it is taken for (sums along the tree round
off at 1e-12; a stale plan list differs by whole seconds)."""


class IncompleteRun(RuntimeError):
    """The records do not hold a complete EPOS round; ``str()`` says what is missing."""


@dataclass
class RoundSeries:
    """The final round's selections and local costs (iterations x members), global responses
    (iterations x dims), and what was filled in (one entry per member with missing iterations)."""

    members: list[int]
    selections: np.ndarray
    local: np.ndarray
    responses: np.ndarray
    seed: int
    known: np.ndarray
    """Which (iteration, member) the records held (or this filled)."""
    answered: np.ndarray
    """Which iterations have the root's global response."""
    local_cost: str = "DISC"
    """EPOS's local cost function (``[epos] local_cost``): what a filled-in plan's local cost is."""
    filled: list[dict[str, Any]] = field(default_factory=list)
    summed: int = 0
    """Iterations whose global response is the sum of the selected plans (the root's record missing)."""


def read_round(
    records: dict[int, list[dict[str, Any]]], members: list[int], run: int, iterations: int, dims: int, seed: int
) -> RoundSeries:
    """The round's series as recorded (a ``planned`` record's seed wins over ``seed``)."""
    shape = (iterations, len(members))
    series = RoundSeries(
        members, np.zeros(shape, dtype=np.int64), np.zeros(shape), np.zeros((iterations, dims)), seed,
        np.zeros(shape, dtype=bool), np.zeros(iterations, dtype=bool),
    )  # fmt: skip
    known, answered = series.known, series.answered
    for column, member in enumerate(members):
        for rec in records.get(member, []):
            if rec["event"] == "planned":
                series.seed = rec["seed"]
            if rec.get("run") != run or rec["event"] != "iteration" or not 0 <= rec["t"] < iterations:
                continue
            t = rec["t"]
            series.selections[t, column], series.local[t, column] = rec["selected"], rec["local_cost"]
            known[t, column] = True
            if "global_response" in rec:
                series.responses[t], answered[t] = rec["global_response"], True
    return series


def fill_holes(series: RoundSeries, plans: dict[int, list[Plan]], folders: dict[int, Path], run: int) -> None:
    """Fill each member's missing iterations (see the module), or raise ``IncompleteRun``."""
    iterations = series.known.shape[0]
    for column, member in enumerate(series.members):
        missing = [int(t) for t in np.flatnonzero(~series.known[:, column])]
        if not missing:
            continue
        deduced = [t for t in missing if _deduce(series, plans, t, column)]
        rest = [t for t in missing if t not in deduced]
        if rest:
            hole = f"agent {member} recorded {iterations - len(missing)} of {iterations} iterations of run {run}"
            _stand_in(series, plans[member], column, rest, _published(folders[member], run), hole)
        series.filled.append({"drone": member, "missing": len(missing), "from_global_response": len(deduced),
                              "from_published_selection": len(rest)})  # fmt: skip
    for t in np.flatnonzero(~series.answered):  # (the root's own records lost: its sum, in another order)
        series.responses[t] = _hover_sum(series, plans, int(t), range(len(series.members)))
        series.summed += 1


def _deduce(series: RoundSeries, plans: dict[int, list[Plan]], t: int, column: int) -> bool:
    """Member ``column``'s selection at ``t`` from the global response less the others' plans."""
    others = [c for c in range(len(series.members)) if c != column]
    if not series.answered[t] or not series.known[t, others].all():
        return False
    remainder = series.responses[t] - _hover_sum(series, plans, t, others)
    options = plans[series.members[column]]
    gaps = [float(np.max(np.abs(p.hover - remainder))) if p.hover.shape == remainder.shape else np.inf for p in options]
    best = int(np.argmin(gaps)) if gaps else -1
    if best < 0 or gaps[best] > MATCH_TOLERANCE:
        return False
    series.selections[t, column], series.local[t, column] = best, _local(series, options, best)
    series.known[t, column] = True
    return True


def _stand_in(
    series: RoundSeries, options: list[Plan], column: int, rest: list[int], chosen: int | None, hole: str
) -> None:
    """The member's published final selection for its iterations ``rest`` (or the hole, raised)."""
    if chosen is None:
        raise IncompleteRun(f"{hole}, and neither the root's global response nor a selection it published fills them")
    if chosen >= len(options):
        raise IncompleteRun(f"{hole}, and the plan it published ({chosen}) is not among its {len(options)} plans")
    for t in rest:
        series.selections[t, column], series.local[t, column] = chosen, _local(series, options, chosen)
        series.known[t, column] = True


def _local(series: RoundSeries, options: list[Plan], index: int) -> float:
    """Plan ``index``'s local cost as the agent computed it (its energy, under DISC)."""
    return float(local_costs(series.local_cost, np.array([p.energy_j for p in options]))[index])


def _hover_sum(series: RoundSeries, plans: dict[int, list[Plan]], t: int, columns: Iterable[int]) -> np.ndarray:
    """The summed hover seconds of the plans the members in ``columns`` selected at ``t``."""
    total = np.zeros(series.responses.shape[1])
    for c in columns:
        total += plans[series.members[c]][series.selections[t, c]].hover
    return total


def _published(folder: Path, run: int) -> int | None:
    """The plan index the member published for ``run`` (its ``selection.json``), if there is one."""
    try:
        selection = json.loads((folder / "selection.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    index = selection.get("plan_index") if isinstance(selection, dict) else None
    return index if selection.get("run") == run and isinstance(index, int) and index >= 0 else None
