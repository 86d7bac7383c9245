"""Plan generators as plug-ins: how each drone's candidate plans are drawn (``[plans] generator``).

A generator has a ``name``, a one-line ``summary`` and ``generate(mission, drone, seed,
hover_seconds, left) -> list[Plan]``, with ``generate_plans``'s meaning: ``seed`` None is the
mission's, ``hover_seconds`` None is ``plans.hover_seconds``, and ``left`` (a ``Leftover``) is a
re-planning round's cells still to sense and battery left (a drone in the air plans from its cell:
``left.start``). It raises ``MissionError`` when the battery allows no plan. Generators are found
through the ``swarmsense.generators`` entry points, as choice methods are (``agents.plugins``).
Every part of the project draws plans through ``draw_plans`` (a re-planning round's through
``replan_plans``), so a mission's generator is used in
``plan``, by the agents and in re-planning rounds alike.
"""

from __future__ import annotations

from typing import Protocol

from swarmsense.agents import plugins
from swarmsense.mission.model.mission_file import Mission, MissionError
from swarmsense.mission.model.plans import Leftover, Plan, generate_plans, home_plan, stay_plan

ENTRY_POINTS = "swarmsense.generators"
DEFAULT = "tours"


class PlanGenerator(Protocol):
    name: str
    summary: str

    def generate(
        self, mission: Mission, drone: int, seed: int | None, hover_seconds: float | None, left: Leftover | None
    ) -> list[Plan]: ...


class Tours:
    name = "tours"
    summary = "the paper's: 5-6 cells drawn among those that need sensing, the exact shortest tour (the default)"

    def generate(
        self, mission: Mission, drone: int, seed: int | None, hover_seconds: float | None, left: Leftover | None
    ) -> list[Plan]:
        return generate_plans(mission, drone, seed, hover_seconds, left)


def draw_plans(
    mission: Mission, drone: int, seed: int | None = None, hover_seconds: float | None = None,
    left: Leftover | None = None,
) -> list[Plan]:  # fmt: skip
    """Drone ``drone``'s plans from the mission's generator (the default looks at no entry point);
    over a mission's slots, its sorties (``model.sorties``: the tours are the paper's)."""
    if mission.mission.slot_count > 1 and left is None:
        from swarmsense.mission.model.sorties import sortie_plans

        return list(sortie_plans(mission, drone, seed))
    name = mission.plans.generator
    if name == DEFAULT:
        return generate_plans(mission, drone, seed, hover_seconds, left)
    found = plugins.load(ENTRY_POINTS, name)
    if found is None:
        raise MissionError(f"plans.generator: {name!r} is not installed ({', '.join(plugins.names(ENTRY_POINTS))})")
    plans: list[Plan] = found.generate(mission, drone, seed, hover_seconds, left)
    return plans


def replan_plans(mission: Mission, agent_id: int, seed: int, hover_seconds: float, left: Leftover) -> list[Plan]:
    """A re-planning round's plans: over the cells still to sense, within the battery left, plus
    "stay" (on the ground), or "fly home" for a drone hovering in the air at cell ``left.start``."""
    start = left.start
    plans = [stay_plan(len(left.remaining)) if start is None else home_plan(mission, start, agent_id)]
    if left.candidates and left.usable_j > 0:
        plans += draw_plans(mission, agent_id, seed, hover_seconds, left)
    return plans
