"""Plan generation, per agent and locally: candidate routes with their energy cost.

Each plan draws k distinct sensing cells (k uniform in [min, max]) among the cells that
require sensing, orders them as the shortest closed tour from the base, hovers the
configured seconds at each and costs ``E = P_f * L / v + P_h * t_hover``. A plan over the
usable battery energy is redrawn. The draw is reproducible from (mission seed, agent id).

A drone re-planned while it hovers in the air plans from where it is: open paths from its
cell through the new cells to the base, and instead of "stay on the ground" its fallback is
"fly home" (``home_plan``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarmsense.agents.params import EposParams
from swarmsense.mission.model.grid import Grid, own_pad
from swarmsense.mission.model.mission_file import Mission, MissionError
from swarmsense.mission.model.power import PowerModel
from swarmsense.mission.model.tour import shortest_tour

MAX_DRAWS_PER_PLAN = 200


@dataclass(frozen=True)
class Plan:
    """A route: cells in visiting order, hover seconds per cell, its length and energy."""

    route: tuple[int, ...]
    hover: np.ndarray
    distance_m: float
    travel_s: float
    hover_s: float
    energy_j: float

    @property
    def flight_s(self) -> float:
        return self.hover_s + self.travel_s


def agent_rng(seed: int, agent_id: int) -> np.random.Generator:
    """A generator of its own per (mission seed, agent): plans do not depend on fleet order."""
    return np.random.default_rng(np.random.SeedSequence([seed, agent_id, 0x5E45]))


def make_plan(
    cells: list[int],
    mission: Mission,
    power: PowerModel,
    hover_seconds: float,
    start: int | None = None,
    pad: tuple[float, float] | None = None,
) -> Plan:
    """The shortest tour over ``cells`` from the base cell (or from ``pad``, a drone's own pad, when
    it has one: the legs to and from the pad count) and back; from ``start`` when in the air."""
    grid = Grid.of(mission.map)
    base, distance = grid.tour_ends(mission.map.base_cell, pad)
    route, length = shortest_tour(base, cells, distance, start)
    hover = np.zeros(grid.cells)
    hover[list(route)] = hover_seconds
    hover_s = hover_seconds * len(route)
    travel_s = length / power.ground_speed_mps
    return Plan(tuple(route), hover, length, travel_s, hover_s, power.energy_j(length, hover_s, len(route)))


def epos_inputs(plans: list[Plan]) -> tuple[np.ndarray, np.ndarray]:
    """An agent's plans as EPOS takes them: the (M, D) hover seconds and each plan's energy (its score)."""
    return np.array([p.hover for p in plans]), np.array([p.energy_j for p in plans])


def stay_plan(cells: int) -> Plan:
    """The re-planning option of not flying at all: no cell, no energy."""
    return Plan((), np.zeros(cells), 0.0, 0.0, 0.0, 0.0)


def home_plan(mission: Mission, start: int, drone: int | None = None) -> Plan:
    """Drone ``drone`` in the air at ``start``, sensing nothing more: straight back to its pad (or the base)."""
    pad = None if drone is None else own_pad(mission, drone)
    return make_plan([], mission, mission.power_of(drone), 0.0, start, pad)


@dataclass(frozen=True)
class Leftover:
    """What a re-planning round plans over for one drone: the seconds each cell still needs, the
    energy its battery still has to spend, and the cell where it hovers (None: on the ground)."""

    remaining: list[float]
    usable_j: float
    start: int | None = None

    @property
    def candidates(self) -> list[int]:
        return [c for c, need in enumerate(self.remaining) if need > 1e-9]


def draw_cells(rng: np.random.Generator, candidates: list[int], low: int, high: int) -> list[int]:
    """``low``..``high`` distinct cells of ``candidates`` (how many uniform), drawn from ``rng``, sorted."""
    k = int(rng.integers(low, high + 1))
    return sorted(int(c) for c in rng.choice(candidates, size=k, replace=False))


def generate_plans(
    mission: Mission,
    agent_id: int,
    seed: int | None = None,
    hover_seconds: float | None = None,
    left: Leftover | None = None,
) -> list[Plan]:
    """``plans.count`` plans of agent ``agent_id``; raises ``MissionError`` if the battery forbids it.

    ``hover_seconds`` overrides ``plans.hover_seconds`` (a re-planning round stretches it so that
    fewer drones keep the swarm's sensing capacity). ``left`` restricts the cells and the energy to
    what a re-planning round has (the cells still to sense, the battery left); then fewer cells than
    ``plans.min_cells`` are allowed, and fewer plans if the battery allows few, and the plans of a
    drone hovering in the air are paths from its cell to the base.
    """
    spec = mission.plans
    hover = spec.hover_seconds if hover_seconds is None else hover_seconds
    power = mission.power_of(agent_id)
    pad = own_pad(mission, agent_id)
    strict, start = left is None, None if left is None else left.start
    if left is None:
        requirements = mission.requirements()
        candidates = [cell for cell, need in enumerate(requirements) if need > 0]
    else:
        candidates = left.candidates
    if spec.min_cells > len(candidates) and strict:
        raise MissionError(
            f"plans.min_cells: {spec.min_cells} cells per plan, but only {len(candidates)} cells require sensing"
        )
    high = min(spec.max_cells, len(candidates))
    low = min(spec.min_cells, high)
    rng = agent_rng(spec.seed if seed is None else seed, agent_id)
    usable = mission.drone.usable_energy_j if left is None else left.usable_j
    plans: list[Plan] = []
    draws = 0
    while len(plans) < spec.count:
        draws += 1
        if draws > MAX_DRAWS_PER_PLAN * spec.count:
            if not strict:
                return plans
            raise MissionError(
                f"drone.battery_mah: only {len(plans)} of {spec.count} plans of agent {agent_id} fit in "
                f"{usable:.0f} J usable after {draws - 1} draws"
            )
        cells = draw_cells(rng, candidates, low, high)
        plan = make_plan(cells, mission, power, hover, start, pad)
        if plan.energy_j <= usable:
            plans.append(plan)
    return plans


def epos_params(mission: Mission, beta: float | None = None) -> EposParams:
    spec = mission.epos
    return EposParams(
        num_iterations=spec.iterations,
        num_children=spec.children,
        global_cost=spec.global_cost,
        scaling=spec.scaling,
        local_cost=spec.local_cost,
        alpha=spec.alpha,
        beta=spec.beta if beta is None else beta,
        java_compat=spec.java_compat,
    )
