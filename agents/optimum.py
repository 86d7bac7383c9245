"""The exact optimum over the same plans: a yardstick for EPOS and any other choice method.

One plan per agent (binary ``x[a, p]``, each agent's summing to 1), the sensed seconds of each cell
the sum of the chosen plans' hover seconds, and a shortfall ``s[c] >= required[c] - sensed[c]``,
``s >= 0``: the paper's inefficiency is ``sum(s) / sum(required)``. A mixed-integer program
solved twice with HiGHS (``highspy``, the solver SciPy's ``milp`` wraps, without SciPy's 35 MB):
first the least shortfall, then, holding it, the least energy (the plans' scores). Each solve has
a share of the time limit; one that runs out gives its best selection and its proven gap.

Small missions only: the paper's (10 agents x 16 plans, 16 cells) solves in well under a second;
the size grows with agents x plans, and the time limit bounds what a larger one costs.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarmsense.agents.choice import MethodError

SHORTFALL_SLACK = 1e-6
"""Hover seconds the second solve may add to the first's least shortfall (its rounding)."""


@dataclass
class Optimum:
    """The selection (one plan index per agent) and how the solver ended."""

    selection: list[int]
    shortfall_s: float
    energy: float
    info: dict[str, Any]


def solve_optimum(
    plans: Sequence[np.ndarray], costs: Sequence[np.ndarray], required: np.ndarray, time_limit_s: float = 60.0
) -> Optimum:
    """The least-shortfall, then least-energy selection (``plans[a]``: agent a's (M_a, D) hover seconds)."""
    import highspy  # (only where the optimum is asked for)

    started = time.perf_counter()
    model = _model(plans, costs, required)
    first = _solve(highspy, model, time_limit_s / 2, shortfall_bound=None)
    bound = first["objective"] + SHORTFALL_SLACK * max(1.0, first["objective"])
    left = max(1.0, time_limit_s - (time.perf_counter() - started))
    second = _solve(highspy, model, left, shortfall_bound=bound, start=first["x"])
    x = second["x"] if second["x"] is not None else first["x"]
    if x is None:
        raise MethodError(
            f"the optimum's solver found no selection within its time limit ({time_limit_s:g} s): "
            "give it more (choice.options.time_limit_s)"
        )
    selection = _selection(x, plans)
    shortfall = float(np.maximum(0.0, required - sum(p[k] for p, k in zip(plans, selection, strict=True))).sum())
    energy = float(sum(c[k] for c, k in zip(costs, selection, strict=True)))
    info = {
        "shortfall_status": first["status"], "shortfall_gap": first["gap"],
        "energy_status": second["status"], "energy_gap": second["gap"],
        "solver_seconds": time.perf_counter() - started, "variables": model.columns, "time_limit_s": time_limit_s,
    }  # fmt: skip
    return Optimum(selection, shortfall, energy, info)


@dataclass
class _Model:
    """The program's columns (the agents' plans, then one shortfall per cell) and its rows."""

    columns: int
    choices: int
    hover: np.ndarray
    """(cells, choices): each plan's hover seconds per cell."""
    energy: np.ndarray
    required: np.ndarray
    offsets: list[int]


def _model(plans: Sequence[np.ndarray], costs: Sequence[np.ndarray], required: np.ndarray) -> _Model:
    offsets = list(np.cumsum([0] + [len(p) for p in plans]))
    hover = np.concatenate([np.asarray(p, dtype=np.float64) for p in plans]).T
    energy = np.concatenate([np.asarray(c, dtype=np.float64) for c in costs])
    choices = int(offsets[-1])
    return _Model(choices + required.size, choices, hover, energy, np.asarray(required, np.float64), offsets)


def _solve(
    highspy: Any, model: _Model, time_limit_s: float, shortfall_bound: float | None, start: np.ndarray | None = None
) -> dict[str, Any]:
    """One solve: least shortfall (``shortfall_bound`` None) or least energy within the bound."""
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("time_limit", float(time_limit_s))
    h.setOptionValue("mip_rel_gap", 0.0)
    h.setOptionValue("mip_abs_gap", 1e-9)
    h.setOptionValue("threads", 1)  # (deterministic, and the machine's other core for the rest)
    cells = model.required.size
    lp = highspy.HighsLp()
    lp.num_col_ = model.columns
    lp.col_cost_ = np.concatenate([model.energy, np.zeros(cells)] if shortfall_bound is not None
                                  else [np.zeros(model.choices), np.ones(cells)])  # fmt: skip
    lp.col_lower_ = np.zeros(model.columns)
    lp.col_upper_ = np.concatenate([np.ones(model.choices), np.full(cells, highspy.kHighsInf)])
    rows, lower, upper = _rows(model, shortfall_bound, highspy.kHighsInf)
    lp.num_row_ = len(lower)
    lp.row_lower_, lp.row_upper_ = np.array(lower), np.array(upper)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.array(np.cumsum([0] + [len(r[0]) for r in rows]), dtype=np.int32)
    lp.a_matrix_.index_ = np.array(np.concatenate([r[0] for r in rows]), dtype=np.int32)
    lp.a_matrix_.value_ = np.array(np.concatenate([r[1] for r in rows]), dtype=np.float64)
    lp.integrality_ = [highspy.HighsVarType.kInteger] * model.choices + [highspy.HighsVarType.kContinuous] * cells
    h.passModel(lp)
    if start is not None:
        solution = highspy.HighsSolution()
        solution.col_value = list(start)
        h.setSolution(solution)
    h.run()
    status = h.modelStatusToString(h.getModelStatus())
    info = h.getInfo()
    feasible = info.primal_solution_status == int(highspy.SolutionStatus.kSolutionStatusFeasible)
    values = np.asarray(h.getSolution().col_value) if feasible else None
    objective = float(info.objective_function_value) if values is not None else float("inf")
    return {"status": status, "gap": float(info.mip_gap), "objective": objective, "x": values}


def _rows(model: _Model, shortfall_bound: float | None, inf: float) -> tuple[list, list[float], list[float]]:
    """One plan per agent; each cell's chosen hover plus its shortfall at least its requirement;
    and for the second solve, the shortfall's sum at most the first's."""
    rows: list[tuple[np.ndarray, np.ndarray]] = []
    lower: list[float] = []
    upper: list[float] = []
    for a in range(len(model.offsets) - 1):
        index = np.arange(model.offsets[a], model.offsets[a + 1])
        rows.append((index, np.ones(index.size)))
        lower.append(1.0)
        upper.append(1.0)
    for c in range(model.required.size):
        used = np.flatnonzero(model.hover[c])
        rows.append((np.append(used, model.choices + c), np.append(model.hover[c, used], 1.0)))
        lower.append(float(model.required[c]))
        upper.append(inf)
    if shortfall_bound is not None:
        index = np.arange(model.choices, model.columns)
        rows.append((index, np.ones(index.size)))
        lower.append(-inf)
        upper.append(float(shortfall_bound))
    return rows, lower, upper


def _selection(x: np.ndarray, plans: Sequence[np.ndarray]) -> list[int]:
    """Each agent's chosen plan from the solution's binaries (the largest, against rounding)."""
    offsets = np.cumsum([0] + [len(p) for p in plans])
    return [int(np.argmax(x[offsets[a] : offsets[a + 1]])) for a in range(len(plans))]
