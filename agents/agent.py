"""The EPOS agent: one sans-IO state machine, the only implementation of the algorithm.

It is fed ``start()``, ``on_up(msg)`` and ``on_down(msg)`` and returns the ``Send``s it wants
delivered; it never touches a socket, a clock or a thread. The in-memory bus and the Zenoh
bus both drive this class, which is why the two give identical selections bit for bit.

The arithmetic follows ``docs/epos-reference.md`` (the Java I-EPOS ``MultiObjectiveIEPOSAgent``)
operation for operation: same order of additions, same tie-breaking random draws.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from swarmsense.agents.costs import GlobalCost, unfairness
from swarmsense.agents.javarandom import JavaRandom
from swarmsense.agents.messages import Down, Send, Up
from swarmsense.agents.params import MAX_CHILDREN, EposParams
from swarmsense.agents.tree import TreeNode


class ProtocolError(ValueError):
    """A message this agent cannot accept now (wrong sender, iteration or phase).

    Buses catch it, count the message as dropped and carry on: a foreign or stale message
    must never corrupt the state or crash the agent.
    """


class NoPlanSelectable(RuntimeError):
    """Every candidate plan has an undefined objective (the Java EPOS crashes here too)."""


@functools.cache
def _combination_bits(k: int) -> list[np.ndarray]:
    """For each child j, whether combination x (0..2^k-1) takes its new response (bit j of x).

    Made once per child count, when first needed: all 17 up to ``MAX_CHILDREN`` at import took
    several ms of every process's start-up, for trees that mostly have two or three children."""
    if not 0 <= k <= MAX_CHILDREN:
        raise ValueError(f"{k} children: at most {MAX_CHILDREN}")
    xs = np.arange(1 << k)
    return [((xs >> j) & 1).astype(bool) for j in range(k)]


def identical(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two float64 vectors of one shape hold the same bits (a cache may reuse what one gave).

    Stricter than ``np.array_equal`` (0.0 and -0.0 differ, equal NaNs match) and 10x as fast, which
    matters: it runs twice per agent and iteration. Where it says no, the agent computes as Java
    always does, so it can never change a result.
    """
    return a.tobytes() == b.tobytes()


class Phase(Enum):
    WAIT_CHILDREN = "wait-children"
    WAIT_PARENT = "wait-parent"
    DONE = "done"


def java_argmin(costs: list[float], rng: JavaRandom) -> int:
    """Java's argmin scan: strict improvement wins, ties replace with probability 1/count.

    The generator is drawn on every tie with the *running* best, exactly as Java does, so
    even a tie that is later beaten consumes a random number. Returns -1 if nothing is
    selectable (all NaN).
    """
    best = float("inf")
    selected = -1
    count = 0
    for index, cost in enumerate(costs):
        if cost < best:
            best = cost
            selected = index
            count = 1
        elif cost == best:
            count += 1
            if rng.next_double() <= 1.0 / count:
                selected = index
    return selected


def weighted_objective(
    global_costs: np.ndarray,
    cost_sums: np.ndarray,
    cost_sums_sq: np.ndarray,
    num_agents: int,
    alpha: float,
    beta: float,
) -> list[float]:
    """``J = (1-alpha-beta) G + alpha U + beta L`` per candidate, as a scan list for ``java_argmin``.

    Only used when alpha > 0 or beta > 0 (Java's condition); otherwise J is exactly G.
    Where the unfairness is undefined (negative radicand), Java throws inside its scan and
    keeps the best found so far, so the list is cut before the first such candidate.
    """
    n = float(num_agents)
    local = cost_sums / n
    spread = unfairness(cost_sums, cost_sums_sq, n)
    total = (1 - alpha - beta) * global_costs + alpha * spread + beta * local
    undefined = np.flatnonzero(np.isnan(spread))
    if undefined.size:
        total = total[: undefined[0]]
    return total.tolist()


@dataclass(slots=True)
class IterationRecord:
    """What an agent settled on at the end of an iteration (after any revert)."""

    iteration: int
    selected: int
    local_cost: float
    global_response: np.ndarray
    global_cost_sum: float
    global_cost_sum_sq: float
    approvals: tuple[bool, ...]


@dataclass
class EposAgent:
    """One EPOS agent.

    ``plans`` is ``(M, D)``; ``plan_costs`` the local cost of each plan. Before iteration 0
    the "previous plan" is a zero vector with local cost 0 (checked against reference run R4).
    """

    node: TreeNode
    plans: np.ndarray
    plan_costs: np.ndarray
    params: EposParams
    cost: GlobalCost
    rng: JavaRandom
    history: list[IterationRecord] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.plans = np.ascontiguousarray(self.plans, dtype=np.float64)
        if self.plans.ndim != 2 or self.plans.shape[0] == 0:
            raise ValueError(f"agent {self.node.agent}: plans must be a non-empty (M, D) array")
        # Candidates are evaluated as columns (see agents.costs): keep the plans that way too.
        self._plans_by_column = np.ascontiguousarray(self.plans.T)
        self._weighted = self.params.alpha > 0 or self.params.beta > 0
        self._dim = self.plans.shape[1]
        self.plan_costs = np.asarray(self.plan_costs, dtype=np.float64)
        self._plan_costs_list = self.plan_costs.tolist()
        self._plan_costs_sq = self.plan_costs * self.plan_costs
        dim = self.plans.shape[1]
        zero = np.zeros(dim)
        self._zero = zero
        k = len(self.node.children)
        self._child_slot = {child: j for j, child in enumerate(self.node.children)}
        self.iteration = -1
        self.phase = Phase.WAIT_CHILDREN
        self.num_agents = 0
        # Own selection (current and previous iteration).
        self.selected = -1
        self.selected_vec = zero
        self.selected_cost = 0.0
        self.prev_selected = -1
        self.prev_vec = zero
        self.prev_cost = 0.0
        # Children's subtree responses and local-cost sums (current and previous).
        self.sub = [zero] * k
        self.sub_prev = [zero] * k
        self.sub_d = [0.0] * k
        self.sub_d_prev = [0.0] * k
        self.sub_d2 = [0.0] * k
        self.sub_d2_prev = [0.0] * k
        self.agg = zero
        self.agg_prev = zero
        self.agg_d = 0.0
        self.agg_d_prev = 0.0
        self.agg_d2 = 0.0
        self.agg_d2_prev = 0.0
        self.approvals = [True] * k
        # Last global response and sums received from the root.
        self.global_response = zero
        self.global_d = 0.0
        self.global_d2 = 0.0
        self._inbox: dict[int, Up] = {}
        self._last_others: np.ndarray | None = None
        self._last_costs = np.zeros(0)

    # ------------------------------------------------------------------ public API
    @property
    def agent(self) -> int:
        return self.node.agent

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def waiting_for(self) -> tuple[int, ...]:
        """Who this agent needs a message from to make progress (for timeout messages)."""
        if self.phase is Phase.WAIT_CHILDREN:
            return tuple(c for c in self.node.children if c not in self._inbox)
        if self.phase is Phase.WAIT_PARENT and self.node.parent is not None:
            return (self.node.parent,)
        return ()

    def start(self) -> list[Send]:
        """Begin iteration 0. Leaves answer with their first UP at once."""
        if self.iteration != -1:
            raise ProtocolError(f"agent {self.agent} already started")
        return self._begin_iteration(0)

    def receive(self, message: Up | Down) -> list[Send]:
        if isinstance(message, Up):
            return self.on_up(message)
        if isinstance(message, Down):
            return self.on_down(message)
        raise ProtocolError(f"agent {self.agent}: not an EPOS message: {type(message).__name__}")

    def on_up(self, msg: Up) -> list[Send]:
        """A child's subtree response. Acts once every child of this iteration reported."""
        slot = self._child_slot.get(msg.sender)
        if slot is None:
            raise ProtocolError(f"agent {self.agent}: UP from {msg.sender}, which is not a child")
        if self.phase is not Phase.WAIT_CHILDREN or msg.iteration != self.iteration:
            raise ProtocolError(
                f"agent {self.agent}: UP of iteration {msg.iteration} from {msg.sender} "
                f"while in iteration {self.iteration} ({self.phase.value})"
            )
        if msg.sender in self._inbox:
            raise ProtocolError(f"agent {self.agent}: duplicate UP from {msg.sender} in iteration {msg.iteration}")
        if msg.response.shape != self.selected_vec.shape:
            raise ProtocolError(f"agent {self.agent}: UP from {msg.sender} has dimension {msg.response.shape}")
        self._inbox[msg.sender] = msg
        if len(self._inbox) < len(self.node.children):
            return []
        return self._bottom_up()

    def on_down(self, msg: Down) -> list[Send]:
        """The parent's feedback: global response, sums, agent count and approval."""
        if self.node.parent is None or msg.sender != self.node.parent:
            raise ProtocolError(f"agent {self.agent}: DOWN from {msg.sender}, which is not the parent")
        if self.phase is not Phase.WAIT_PARENT or msg.iteration != self.iteration:
            raise ProtocolError(
                f"agent {self.agent}: DOWN of iteration {msg.iteration} while in iteration "
                f"{self.iteration} ({self.phase.value})"
            )
        if msg.response.shape != self.selected_vec.shape:
            raise ProtocolError(f"agent {self.agent}: DOWN has dimension {msg.response.shape}")
        self.num_agents = msg.num_agents
        return self._top_down(msg.response, msg.cost_sum, msg.cost_sum_sq, msg.approved)

    # ------------------------------------------------------------------ iteration
    def _begin_iteration(self, iteration: int) -> list[Send]:
        self.iteration = iteration
        self.phase = Phase.WAIT_CHILDREN
        self._inbox = {}
        if iteration > 0:
            self.prev_selected = self.selected
            self.prev_vec = self.selected_vec
            self.prev_cost = self.selected_cost
            self.agg_prev = self.agg
            self.agg_d_prev = self.agg_d
            self.agg_d2_prev = self.agg_d2
            if self.node.children:
                self.sub_prev = list(self.sub)
                self.sub_d_prev = list(self.sub_d)
                self.sub_d2_prev = list(self.sub_d2)
        if self.node.is_leaf:
            return self._bottom_up()
        return []

    def _bottom_up(self) -> list[Send]:
        children = self.node.children
        ups = [self._inbox[c] for c in children]
        if self.iteration == 0:
            self.num_agents = 1 + sum(u.subtree_size for u in ups)
            approvals = [True] * len(children)
        elif children:
            approvals = self._choose_approvals(ups)
        else:
            approvals = []
        agg = self._zero
        agg_d = 0.0
        agg_d2 = 0.0
        for j, up in enumerate(ups):
            if approvals[j]:
                self.sub[j], self.sub_d[j], self.sub_d2[j] = up.response, up.cost_sum, up.cost_sum_sq
            else:
                self.sub[j], self.sub_d[j], self.sub_d2[j] = self.sub_prev[j], self.sub_d_prev[j], self.sub_d2_prev[j]
            agg = agg + self.sub[j]
            agg_d += self.sub_d[j]
            agg_d2 += self.sub_d2[j]
        self.approvals = approvals
        self.agg, self.agg_d, self.agg_d2 = agg, agg_d, agg_d2
        self._select_plan()
        response = self.agg + self.selected_vec
        cost_sum = self.agg_d + self.selected_cost
        cost_sum_sq = self.agg_d2 + self.selected_cost * self.selected_cost
        if self.node.parent is None:
            return self._top_down(response, cost_sum, cost_sum_sq, True)
        self.phase = Phase.WAIT_PARENT
        up = Up(self.iteration, self.agent, response, cost_sum, cost_sum_sq, self.num_agents)
        return [Send(self.node.parent, up)]

    def _choose_approvals(self, ups: list[Up]) -> list[bool]:
        """Evaluate all 2^k new/previous combinations of the children's subtree responses.

        Combination ``x`` takes child ``j``'s new response where bit ``j`` of ``x`` is set,
        its previous one otherwise, summed in child order as Java does. (Java starts the sum
        at 0.0; skipping that changes at most the sign of a zero, which no cost can see.)
        """
        k = len(ups)
        others = self.global_response
        for j in range(k):
            others = others - self.sub_prev[j]
        if all(identical(up.response, self.sub_prev[j]) for j, up in enumerate(ups)):
            # Every child re-sent its previous response (common once EPOS settles): all 2^k
            # combinations are the same vector, so one evaluation gives every cost bit for bit.
            combo = self.sub_prev[0]
            for j in range(1, k):
                combo = combo + self.sub_prev[j]
            costs = np.repeat(self.cost.batch((others + combo)[:, None]), 1 << k)
        else:
            bits = _combination_bits(k)
            combos = np.where(bits[0], ups[0].response[:, None], self.sub_prev[0][:, None])
            for j in range(1, k):
                combos = combos + np.where(bits[j], ups[j].response[:, None], self.sub_prev[j][:, None])
            costs = self.cost.batch(others[:, None] + combos)
        if self._weighted:
            scan = weighted_objective(
                costs, *self._combination_sums(ups), self.num_agents, self.params.alpha, self.params.beta
            )
        else:
            scan = costs.tolist()
        winner = java_argmin(scan, self.rng)
        # Java decodes -1 (nothing selectable) with integer division: every child rejected.
        return [winner >= 0 and bool((winner >> j) & 1) for j in range(k)]

    def _combination_sums(self, ups: list[Up]) -> tuple[np.ndarray, np.ndarray]:
        """``O_D + D(x)`` and ``O_D2 + D2(x)`` for every combination x (Java's order)."""
        count = 1 << len(ups)
        combo_d = [0.0] * count
        combo_d2 = [0.0] * count
        others_d = self.global_d
        others_d2 = self.global_d2
        for j, up in enumerate(ups):
            new_d, new_d2 = up.cost_sum, up.cost_sum_sq
            old_d, old_d2 = self.sub_d_prev[j], self.sub_d2_prev[j]
            others_d -= old_d
            others_d2 -= old_d2
            for x in range(count):
                if (x >> j) & 1:
                    combo_d[x] += new_d
                    combo_d2[x] += new_d2
                else:
                    combo_d[x] += old_d
                    combo_d2[x] += old_d2
        return others_d + np.array(combo_d), others_d2 + np.array(combo_d2)

    def _select_plan(self) -> None:
        if self.node.children:
            others = ((self.global_response - self.prev_vec) - self.agg_prev) + self.agg
        else:
            # A leaf's aggregates are zero vectors: adding them changes at most a zero's sign.
            others = self.global_response - self.prev_vec
        if self._last_others is not None and identical(others, self._last_others):
            costs = self._last_costs  # same candidates as last iteration: the same costs, bit for bit
        else:
            costs = self.cost.batch(others[:, None] + self._plans_by_column)
            self._last_others, self._last_costs = others, costs
        if self._weighted:
            prev_cost = self.prev_cost
            cur_d = ((self.global_d - self.agg_d_prev) + self.agg_d) - prev_cost
            cur_d2 = ((self.global_d2 - self.agg_d2_prev) + self.agg_d2) - prev_cost * prev_cost
            scan = weighted_objective(
                costs,
                cur_d + self.plan_costs,
                cur_d2 + self._plan_costs_sq,
                self.num_agents,
                self.params.alpha,
                self.params.beta,
            )
        else:
            scan = costs.tolist()
        chosen = java_argmin(scan, self.rng)
        if chosen < 0:
            raise NoPlanSelectable(
                f"agent {self.agent}, iteration {self.iteration}: no plan has a defined cost (all candidates are NaN)"
            )
        self.selected = chosen
        self.selected_vec = self.plans[chosen]
        self.selected_cost = self._plan_costs_list[chosen]

    def _top_down(self, response: np.ndarray, cost_sum: float, cost_sum_sq: float, approved: bool) -> list[Send]:
        self.global_response = response
        self.global_d = cost_sum
        self.global_d2 = cost_sum_sq
        if not approved:
            self.selected = self.prev_selected
            self.selected_vec = self.prev_vec
            self.selected_cost = self.prev_cost
            self.agg, self.agg_d, self.agg_d2 = self.agg_prev, self.agg_d_prev, self.agg_d2_prev
            if self.node.children:
                self.sub = list(self.sub_prev)
                self.sub_d = list(self.sub_d_prev)
                self.sub_d2 = list(self.sub_d2_prev)
                self.approvals = [False] * len(self.node.children)
        sends = [
            Send(child, Down(self.iteration, self.agent, response, cost_sum, cost_sum_sq, self.num_agents, ok))
            for child, ok in zip(self.node.children, self.approvals, strict=True)
        ]
        self.history.append(
            IterationRecord(
                self.iteration,
                self.selected,
                self.selected_cost,
                response,
                cost_sum,
                cost_sum_sq,
                tuple(self.approvals),
            )
        )
        if self.iteration + 1 >= self.params.num_iterations:
            self.phase = Phase.DONE
            return sends
        return sends + self._begin_iteration(self.iteration + 1)
