"""An example plug-in for swarmsense: ``fair``, EPOS with its unfairness weight set.

EPOS's complex cost is ``(1 - alpha - beta) * global + alpha * unfairness + beta * local``;
unfairness is the spread of the agents' local costs, here the planned energy of each drone, so a
positive alpha asks the swarm to share the work more evenly across batteries. Because the method
only tunes EPOS's parameters (``tune``), it runs wherever EPOS runs: in ``swarmsense plan`` and
``experiment``, and in the agent processes over the mesh (``launch --method fair``, the demo).

Installed (``pip install examples/plugin``), it is listed by ``swarmsense methods``; its entry
point is the only thing that tells swarmsense about it (see this folder's ``pyproject.toml``).
"""

from __future__ import annotations

import dataclasses

from swarmsense.agents.builtin_methods import Epos
from swarmsense.agents.params import EposParams

ALPHA = 0.2
"""The weight of unfairness (the mission's beta stays; alpha + beta must not exceed 1)."""


class Fair(Epos):
    name = "fair"
    summary = f"EPOS with alpha = {ALPHA:g}: the drones' planned energy spread evenly too (an example plug-in)"

    def tune(self, params: EposParams) -> EposParams:
        return dataclasses.replace(params, alpha=ALPHA, beta=min(params.beta, 1.0 - ALPHA))
