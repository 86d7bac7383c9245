"""An example plug-in for swarmsense: ``fair``, EPOS with its unfairness weight set, and
``short-tours``, a plan generator of the shortest tours the mission allows.

EPOS's complex cost is ``(1 - alpha - beta) * global + alpha * unfairness + beta * local``;
unfairness is the spread of the agents' local costs, here the planned energy of each drone, so a
positive alpha asks the swarm to share the work more evenly across batteries. Because the method
only tunes EPOS's parameters (``tune``), it runs wherever EPOS runs: in ``swarmsense plan`` and
``experiment``, and in the agent processes over the mesh (``launch --method fair``, the demo).

``short-tours`` draws the built-in tours with ``plans.max_cells`` lowered to ``plans.min_cells``:
more drones' worth of shorter trips (a mission chooses it with ``[plans] generator``).

Installed (``pip install examples/plugin``), both are listed by ``swarmsense methods``; their entry
points are the only thing that tells swarmsense about them (see this folder's ``pyproject.toml``).
"""

from __future__ import annotations

import dataclasses

from swarmsense.agents.builtin_methods import Epos
from swarmsense.agents.params import EposParams
from swarmsense.mission.model.generators import Tours
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.plans import Leftover, Plan

ALPHA = 0.2
"""The weight of unfairness (the mission's beta stays; alpha + beta must not exceed 1)."""


class Fair(Epos):
    name = "fair"
    summary = f"EPOS with alpha = {ALPHA:g}: the drones' planned energy spread evenly too (an example plug-in)"

    def tune(self, params: EposParams) -> EposParams:
        return dataclasses.replace(params, alpha=ALPHA, beta=min(params.beta, 1.0 - ALPHA))


class ShortTours(Tours):
    name = "short-tours"
    summary = "the built-in tours of plans.min_cells cells only: shorter trips (an example plug-in)"

    def generate(
        self, mission: Mission, drone: int, seed: int | None, hover_seconds: float | None, left: Leftover | None
    ) -> list[Plan]:
        plans = mission.plans.model_copy(update={"max_cells": mission.plans.min_cells})
        return super().generate(mission.model_copy(update={"plans": plans}), drone, seed, hover_seconds, left)
