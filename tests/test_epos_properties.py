"""Properties of the EPOS agent that hold for any data (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmsense.agents.agent import NoPlanSelectable
from swarmsense.agents.costs import lsum, make_global_cost
from swarmsense.agents.javarandom import JavaRandom, agent_generators
from swarmsense.agents.memory_bus import MemoryBus
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import build_agents, collect, run_epos
from swarmsense.agents.tree import build_tree

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def problems(draw: st.DrawFn) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, int]:
    agents = draw(st.integers(1, 14))
    plans = draw(st.integers(1, 6))
    dim = draw(st.integers(2, 9))
    children = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    # Small integers make exact ties frequent, which exercises the random tie-breaking.
    discrete = draw(st.booleans())
    sets = [
        (rng.integers(0, 3, size=(plans, dim)) if discrete else rng.normal(size=(plans, dim))).astype(float)
        for _ in range(agents)
    ]
    scores = [rng.random(plans) for _ in range(agents)]
    target = rng.random(dim) * 3
    return sets, scores, target, children


@FAST
@given(
    problems(),
    st.sampled_from(["VAR", "STD", "RSS", "SQR", "RMSE", "XCORR"]),
    st.sampled_from(["STD", "UNIT-LENGTH", "MIN-MAX"]),
)
def test_global_cost_never_increases_with_alpha_and_beta_zero(problem, cost: str, scaling: str) -> None:
    plans, scores, target, children = problem
    params = EposParams(num_iterations=12, num_children=children, global_cost=cost, scaling=scaling)
    try:
        run = run_epos(plans, scores, params, target)
    except NoPlanSelectable:
        return  # every candidate's cost is NaN (e.g. MIN-MAX of a constant response): no run to check
    finite = run.global_cost[np.isfinite(run.global_cost)]
    if len(finite) == len(run.global_cost):
        assert np.all(np.diff(run.global_cost) <= 0), run.global_cost


def count_reverted_agents(plans, scores, target, children: int, params: EposParams) -> int:
    """Run EPOS; assert every agent below a rejected edge kept its previous choice; count them."""
    agents, _ = build_agents(plans, scores, params, target)
    MemoryBus(agents).run()
    by_id = {a.agent: a for a in agents}
    tree = build_tree(list(by_id), children)

    def ancestors(agent: int) -> list[int]:
        chain = [agent]
        while tree[chain[-1]].parent is not None:
            chain.append(tree[chain[-1]].parent)
        return chain

    def approved(agent: int, t: int) -> bool:
        parent = tree[agent].parent
        return by_id[parent].history[t].approvals[tree[parent].children.index(agent)]

    rejections = 0
    for t in range(1, params.num_iterations):
        for agent in by_id.values():
            if any(not approved(a, t) for a in ancestors(agent.agent)[:-1]):
                rejections += 1
                assert agent.history[t].selected == agent.history[t - 1].selected
                assert agent.history[t].local_cost == agent.history[t - 1].local_cost
    return rejections


@FAST
@given(problems(), st.floats(0, 0.5), st.floats(0, 0.5))
def test_rejected_child_reverts_its_whole_subtree(problem, alpha: float, beta: float) -> None:
    plans, scores, target, children = problem
    params = EposParams(num_iterations=8, num_children=children, local_cost="DISC", alpha=alpha, beta=beta)
    count_reverted_agents(plans, scores, target, children, params)


def test_rejections_happen_on_the_reference_data_and_revert_whole_subtrees() -> None:
    from conftest import DATA

    from swarmsense.agents.formats import agent_plan_files, read_plans

    data = [read_plans(f, 16, 100) for f in agent_plan_files(DATA / "datasets" / "gaussian", 10)]
    params = EposParams(num_iterations=40)
    reverted = count_reverted_agents([p for _, p in data], [s for s, _ in data], None, 2, params)
    assert reverted > 100


@FAST
@given(problems())
def test_global_response_is_exactly_the_tree_sum_of_the_final_selections(problem) -> None:
    plans, scores, target, children = problem
    params = EposParams(num_iterations=10, num_children=children)
    agents, cost = build_agents(plans, scores, params, target)
    MemoryBus(agents).run()
    by_id = {a.agent: a for a in agents}
    tree = build_tree(list(by_id), children)

    def subtree(agent: int) -> np.ndarray:
        total = np.zeros(plans[0].shape[1])
        for child in tree[agent].children:
            total = total + subtree(child)
        return total + by_id[agent].plans[by_id[agent].history[-1].selected]

    root = next(a for a in agents if a.node.is_root)
    assert np.array_equal(root.history[-1].global_response, subtree(root.agent))
    run = collect(agents, cost, params)
    assert run.selections.shape == (10, len(plans))


def test_java_random_matches_known_java_values() -> None:
    assert JavaRandom(0).next_long() == -4962768465676381896
    assert JavaRandom(42).next_double() == 0.7275636800328681
    assert JavaRandom(42).next_int() == -1170105035  # new Random(42).nextInt()
    master = JavaRandom(0)
    seeds = [master.next_long(), master.next_long()]
    assert [g.next_double() for g in agent_generators(2)] == [JavaRandom(s).next_double() for s in seeds]


@settings(max_examples=200, deadline=None)
@given(st.integers(-(2**63), 2**63 - 1))
def test_java_random_doubles_lie_in_the_unit_interval(seed: int) -> None:
    rng = JavaRandom(seed)
    values = [rng.next_double() for _ in range(5)]
    assert all(0.0 <= v < 1.0 for v in values)
    again = JavaRandom(seed)
    assert values == [again.next_double() for _ in range(5)]


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 300), st.integers(1, 40), st.integers(0, 2**32 - 1), st.booleans())
def test_lsum_adds_left_to_right_like_java(d: int, k: int, seed: int, transposed: bool) -> None:
    rng = np.random.default_rng(seed)
    values = rng.normal(size=(d, k)) * 10.0 ** rng.integers(-8, 8, size=(d, k))
    if transposed:
        values = np.asfortranarray(values)
    expected = []
    for column in range(k):
        total = 0.0
        for row in range(d):
            total += float(values[row, column])
        expected.append(total)
    assert lsum(values).tolist() == expected
    assert float(lsum(values[:, 0])) == expected[0]


def test_tree_of_ten_with_two_children_matches_the_reference() -> None:
    tree = build_tree(list(range(10)), 2)
    assert tree[9].parent is None
    assert {a: tree[a].children for a in (9, 8, 7, 6, 5)} == {9: (8, 7), 8: (6, 5), 7: (4, 3), 6: (2, 1), 5: (0,)}
    assert all(tree[a].is_leaf for a in (4, 3, 2, 1, 0))


def test_rss_java_compat_scales_the_target_with_zscore() -> None:
    target = np.array([60.0, 0.0, 60.0, 60.0])
    x = np.array([50.0, 10.0, 60.0, 70.0])
    intended = make_global_cost("RSS", target, "UNIT-LENGTH").single(x)
    compat = make_global_cost("RSS", target, "UNIT-LENGTH", java_compat=True).single(x)
    assert intended < 0.1
    assert compat > 2.0  # ||u(x) - z(y)||^2 cannot be small: z(y) has norm sqrt(d)
