"""EPOS run parameters shared by every agent of a run."""

from __future__ import annotations

from dataclasses import dataclass

from swarmsense.agents.costs import GLOBAL_COSTS, LOCAL_COSTS, SCALINGS, CostConfigError

MAX_CHILDREN = 16


@dataclass(frozen=True, slots=True)
class EposParams:
    """What the Java EPOS reads from ``epos.properties`` (and a mission's ``[epos]`` table).

    ``java_compat`` switches RSS to the Java defect (target always z-scored); everything
    else is Java-exact in both modes.
    """

    num_iterations: int = 40
    num_children: int = 2
    global_cost: str = "VAR"
    scaling: str = "STD"
    local_cost: str = "INDEX"
    alpha: float = 0.0
    beta: float = 0.0
    java_compat: bool = False

    def __post_init__(self) -> None:
        if self.num_iterations < 1:
            raise CostConfigError(f"num_iterations must be at least 1, got {self.num_iterations}")
        if not 1 <= self.num_children <= MAX_CHILDREN:
            # Each parent evaluates 2^children approval combinations per iteration.
            raise CostConfigError(f"numChildren must be between 1 and {MAX_CHILDREN}, got {self.num_children}")
        if self.global_cost.upper() not in GLOBAL_COSTS:
            raise CostConfigError(
                f"unknown global cost function {self.global_cost!r}; expected one of {', '.join(GLOBAL_COSTS)}"
            )
        if self.scaling.upper() not in SCALINGS:
            raise CostConfigError(f"unknown scaling {self.scaling!r}; expected one of {', '.join(SCALINGS)}")
        if self.local_cost.upper() not in LOCAL_COSTS:
            raise CostConfigError(
                f"unknown local cost function {self.local_cost!r}; expected one of {', '.join(LOCAL_COSTS)}"
            )
