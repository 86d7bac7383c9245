"""The Zenoh bus with real sessions on loopback: same results as the in-memory bus, a hostile
wire that changes nothing, and members that vanish or go silent ending the round clearly."""

from __future__ import annotations

import asyncio

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from meshkit import close_all, make_buses, mesh_result, open_hub, open_peer, random_problem, total_drops
from test_transport import msgpack_values

from swarmsense.agents.mesh_bus import AUDIT_S, MeshBus, RoundConfig, RoundFailed
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import build_hosted_agents, run_epos
from swarmsense.agents.tree import build_tree
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace, agent_of
from swarmsense.transport.membership import CONFIRM_S

PARAMS = EposParams(num_iterations=12, global_cost="RSS", scaling="UNIT-LENGTH", local_cost="DISC")


async def _mesh_round(members, groups, problem, params, run=1):
    hub, endpoints = await open_hub()
    meshes = [await open_peer(endpoints) for _ in groups]
    keys = KeySpace("busround")
    try:
        buses, cost = make_buses(meshes, groups, members, problem, params, keys, RoundConfig(run=run, step_timeout=5))
        reports = await asyncio.gather(*(b.run() for b in buses))
        return mesh_result(buses, cost, params), reports
    finally:
        await close_all([*meshes, hub])


@pytest.mark.parametrize(
    ("members", "groups", "params", "ties"),
    [
        (list(range(1, 8)), [[k] for k in range(1, 8)], PARAMS, False),
        ([3, 5, 8, 13, 21, 34, 55, 89, 144], [[3, 5, 8, 13, 21], [34, 55, 89, 144]], PARAMS, True),
        (
            list(range(10, 20)),
            [[10, 11, 12], [13, 14, 15], [16, 17, 18, 19]],
            EposParams(num_iterations=10, num_children=3, alpha=0.2, beta=0.3, global_cost="VAR", local_cost="INDEX"),
            True,
        ),
    ],
    ids=["one-agent-per-session", "sparse-ids-two-sessions", "weighted-three-children"],
)
async def test_the_mesh_bus_gives_the_in_memory_selections_bit_for_bit(members, groups, params, ties):
    problem = random_problem(len(members), seed=len(members), ties=ties)
    sets, scores, target = problem
    expected = run_epos(sets, scores, params, target, members=members)
    got, reports = await _mesh_round(members, groups, problem, params)
    assert np.array_equal(got.selections, expected.selections)
    assert np.array_equal(got.global_response, expected.global_response)
    assert got.global_cost.tolist() == expected.global_cost.tolist()
    assert got.local_cost.tolist() == expected.local_cost.tolist()
    assert total_drops(reports) == {}
    internal = sum(1 for node in build_tree(members, params.num_children).values() if node.children)
    # One UP per non-root agent and one DOWN per parent, per iteration.
    assert sum(r.sent for r in reports) == params.num_iterations * (len(members) - 1 + internal)


# ---------------------------------------------------------------------------------------- hostile wire

MEMBERS = list(range(1, 8))  # tree: 7 -> (6, 5); 6 -> (4, 3); 5 -> (2, 1)
EARLY = [[7], [6, 5], [4, 3]]  # these buses are up before the attack
LATE = [[2, 1]]  # joins after the attack, so every hostile payload is already queued
TREE = build_tree(MEMBERS, 2)

envelope_like = st.fixed_dictionaries(
    {
        "version": st.sampled_from([1, 2, "1"]),
        "mission": st.sampled_from(["hostile", "other", ""]),
        "run": st.sampled_from([1, 0, -1, 2**40]),
        "iteration": st.integers(-2, 3),
        "sender": st.sampled_from([1, 3, 4, 99]),
        "body": msgpack_values,
    }
)
fuzz = st.lists(
    st.binary(max_size=120)
    | msgpack_values.map(lambda v: msgpack.packb(v, use_bin_type=True))
    | envelope_like.map(lambda v: msgpack.packb(v, use_bin_type=True)),
    min_size=1,
    max_size=10,
)


def _subscribers(key_owner: tuple[str, int], groups) -> int:
    """How many of ``groups``' buses subscribe to ``up/<c>`` or ``down/<p>``."""
    kind, agent = key_owner
    if kind == "up":
        return sum(1 for g in groups if TREE[agent].parent in g)
    return sum(1 for g in groups if any(TREE[c].parent == agent for c in g))


def _crafted(keys: KeySpace, dim: int):
    """(key, payload, expected drop reason, receivers) of messages each check must catch."""
    good_up = {"response": bytes(8 * dim), "cost_sum": 0.0, "cost_sum_sq": 0.0, "subtree_size": 1}
    good_down = {
        "response": bytes(8 * dim),
        "cost_sum": 0.0,
        "cost_sum_sq": 0.0,
        "num_agents": 7,
        "approved": {4: True, 3: True},
    }
    up4, down6 = keys.up(1, 4), keys.down(1, 6)
    return [
        (up4, pack("other-mission", 1, 0, 4, good_up), "foreign-mission"),
        (up4, pack("hostile", 0, 0, 4, good_up), "other-run"),
        (up4, pack("hostile", 1, 0, 3, good_up), "sender-mismatch"),
        (up4, pack("hostile", 1, 0, 4, {**good_up, "response": bytes(8)}), "invalid-body"),
        (up4, pack("hostile", 1, 0, 4, {**good_up, "cost_sum": float("nan")}), "invalid-body"),
        (up4, pack("hostile", 1, 0, 4, {"response": bytes(8 * dim)}), "invalid-body"),
        (up4, pack("hostile", 1, 5000, 4, good_up), "protocol"),  # an iteration long past or to come
        (down6, pack("hostile", 1, 0, 6, {**good_down, "num_agents": 0}), "invalid-body"),
        (down6, pack("hostile", 1, 5000, 6, good_down), "protocol"),
    ]


async def _hostile_round(payloads: list[bytes]) -> None:
    problem = random_problem(len(MEMBERS), seed=11, ties=True)
    sets, scores, target = problem
    dim = sets[0].shape[1]
    expected = run_epos(sets, scores, PARAMS, target, members=MEMBERS)
    keys = KeySpace("hostile")
    hub, endpoints = await open_hub()
    meshes = [await open_peer(endpoints) for _ in EARLY + LATE]
    attacker = await open_peer(endpoints)
    try:
        buses, cost = make_buses(meshes, EARLY + LATE, MEMBERS, problem, PARAMS, keys, RoundConfig(step_timeout=5))
        # Strangers' tokens: a member the fleet does not have, and its "done" for this run.
        attacker.declare_token(keys.alive(99))
        attacker.declare_token(keys.done(1, 99))
        early = [asyncio.create_task(b.run()) for b in buses[: len(EARLY)]]
        targets = [("up", c) for c in (6, 5, 4, 3, 2, 1)] + [("down", p) for p in (7, 6, 5)]
        publishers = {t: attacker.publisher(keys.up(1, t[1]) if t[0] == "up" else keys.down(1, t[1])) for t in targets}
        # Wait until the early buses listen to every target that has a subscriber among them.
        listened = [p for t, p in publishers.items() if _subscribers(t, EARLY)]
        assert await attacker.wait_matching(listened, 10.0) == []
        expected_drops: dict[str, int] = {}
        for payload in payloads:
            for target, publisher in publishers.items():
                publisher.put(payload)
                expected_drops["fuzz"] = expected_drops.get("fuzz", 0) + _subscribers(target, EARLY)
        for key, payload, reason in _crafted(keys, dim):
            attacker.put(key, payload)
            owner = ("up", 4) if "/up/" in key else ("down", 6)
            expected_drops[reason] = expected_drops.get(reason, 0) + (
                _subscribers(owner, EARLY) * (2 if owner[0] == "down" and reason == "protocol" else 1)
            )
        # Replays of the real traffic: every message once more right away (duplicate), and again later (stale).
        seen: list[tuple[str, bytes]] = []
        own = set(payloads)
        inbox = attacker.inbox()
        attacker.subscribe(f"{keys.root}/epos/**", inbox)
        await asyncio.sleep(0.3)  # let every hostile payload reach the early buses' inboxes
        late = [asyncio.create_task(b.run()) for b in buses[len(EARLY) :]]
        rounds = asyncio.gather(*early, *late)
        replays = 0
        while not rounds.done():
            try:
                key, payload = await inbox.get(0.05)
            except TimeoutError:
                continue
            if payload in own:
                continue
            own.add(payload)
            seen.append((key, payload))
            attacker.put(key, payload)
            replays += 1
            if len(seen) % 5 == 0:
                attacker.put(*seen[len(seen) // 2])
                replays += 1
        reports = await rounds
    finally:
        await close_all([*meshes, attacker, hub])
    got = mesh_result(buses, cost, PARAMS)
    assert np.array_equal(got.selections, expected.selections)
    assert got.global_cost.tolist() == expected.global_cost.tolist()
    drops = total_drops(reports)
    fuzz_reasons = {"undecodable", "invalid", "oversize", "foreign-mission", "other-run", "sender-mismatch"}
    crafted = {r: n for r, n in expected_drops.items() if r != "fuzz"}
    counted_fuzz = sum(drops.get(r, 0) for r in fuzz_reasons | {"invalid-body"}) - sum(
        n for r, n in crafted.items() if r != "protocol"
    )
    assert counted_fuzz == expected_drops["fuzz"]
    for reason in ("foreign-mission", "other-run", "sender-mismatch", "invalid-body"):
        assert drops.get(reason, 0) >= crafted[reason]
    assert drops["protocol"] >= crafted["protocol"] + 1  # the stale iterations, and replays that arrived in time
    assert replays > 0
    assert all(b.alive.strangers == {99} for b in buses)


@settings(
    max_examples=3,  # (1-2 s each: a whole round of 8 sessions; the fast tier's minute)
    deadline=None,
    phases=[Phase.explicit, Phase.reuse, Phase.generate],  # each example is a real round: no slow shrinking
    suppress_health_check=[HealthCheck.too_slow],
)
@given(fuzz)
def test_a_hostile_wire_is_dropped_and_counted_and_the_round_still_completes_exactly(payloads):
    asyncio.run(_hostile_round(payloads))


# ---------------------------------------------------------------------------------------- failures


async def test_a_member_that_never_joins_ends_the_round_naming_it():
    hub, endpoints = await open_hub()
    mesh = await open_peer(endpoints)
    try:
        problem = random_problem(3)
        buses, _ = make_buses(
            [mesh], [[1, 2]], [1, 2, 3], problem, PARAMS, KeySpace("nojoin"), RoundConfig(join_timeout=0.5)
        )
        with pytest.raises(RoundFailed, match=r"members 3 did not join within 0.5 s"):
            await buses[0].run()
    finally:
        await close_all([mesh, hub])


async def _member_2_leaves_under_way(buses, meshes) -> list[asyncio.Task]:
    """Run the round of agents 1, 2 and 3 (one a session) and close agent 2's once it is well under way."""
    tasks = [asyncio.create_task(b.run()) for b in buses]
    for _ in range(500):  # bounded: until the round is well under way
        if len(buses[0].agents[1].history) > 20:
            break
        await asyncio.sleep(0.01)
    tasks[1].cancel()
    await meshes[1].close()
    return tasks


@pytest.mark.slow  # (real timers: a departure's 2 s confirmation)
async def test_a_member_that_leaves_mid_round_ends_it_on_the_others():
    hub, endpoints = await open_hub()
    meshes = [await open_peer(endpoints) for _ in range(3)]
    params = EposParams(num_iterations=100_000, global_cost="RSS", scaling="UNIT-LENGTH", local_cost="DISC")
    try:
        buses, _ = make_buses(
            meshes, [[1], [2], [3]], [1, 2, 3], random_problem(3), params, KeySpace("leave"), RoundConfig()
        )
        tasks = await _member_2_leaves_under_way(buses, meshes)
        started = asyncio.get_running_loop().time()
        for task in (tasks[0], tasks[2]):
            with pytest.raises(RoundFailed, match="member 2 left the mesh mid-round"):
                await asyncio.wait_for(task, 5.0)
        assert asyncio.get_running_loop().time() - started < 5.0
    finally:
        await close_all([*meshes, hub])


class _DeafToTwo(MeshBus):
    """A bus that never hears member 2's token vanish: the liveliness event lost on the way."""

    def _liveliness(self, key: str, present: bool) -> None:
        if present or agent_of(key) != 2 or not key.startswith(self._alive_prefix):
            super()._liveliness(key, present)


@pytest.mark.slow  # (a few seconds of real confirmation time)
async def test_a_departure_whose_event_was_lost_is_found_by_asking_the_mesh_before_the_step_timeout():
    hub, endpoints = await open_hub()
    meshes = [await open_peer(endpoints) for _ in range(3)]
    params = EposParams(num_iterations=100_000, global_cost="RSS", scaling="UNIT-LENGTH", local_cost="DISC")
    try:
        keys, config = KeySpace("deaf"), RoundConfig(step_timeout=8.0)
        problem = random_problem(3)
        deaf, _ = make_buses(meshes[:1], [[1]], [1, 2, 3], problem, params, keys, config, bus=_DeafToTwo)
        others, _ = make_buses(meshes[1:], [[2], [3]], [1, 2, 3], problem, params, keys, config)
        tasks = await _member_2_leaves_under_way([*deaf, *others], meshes)
        started = asyncio.get_running_loop().time()
        with pytest.raises(RoundFailed, match="member 2 left the mesh mid-round"):
            await asyncio.wait_for(tasks[0], 8.0)
        waited = asyncio.get_running_loop().time() - started
        assert CONFIRM_S <= waited < AUDIT_S + CONFIRM_S + 1.0 < config.step_timeout, waited
        assert deaf[0].report.unheard == 1 and 2 not in deaf[0].alive.present
        with pytest.raises(RoundFailed, match="member 2 left"):  # (the member that heard it, as ever)
            await asyncio.wait_for(tasks[2], 5.0)
    finally:
        await close_all([*meshes, hub])


async def test_a_member_that_is_present_but_silent_times_out_naming_whom_it_waits_for():
    hub, endpoints = await open_hub()
    mesh = await open_peer(endpoints)
    ghost = await open_peer(endpoints)
    keys = KeySpace("silent")
    try:
        ghost.declare_token(keys.alive(1))  # agent 1 "joins" but never sends anything
        ghost.subscribe(keys.down(1, 3), ghost.inbox())
        problem = random_problem(3)
        buses, _ = make_buses([mesh], [[2, 3]], [1, 2, 3], problem, PARAMS, keys, RoundConfig(step_timeout=0.5))
        with pytest.raises(RoundFailed, match=r"no message for 0.5 s; .*agent 3 waits for children 1 in iteration 0"):
            await buses[0].run()
    finally:
        await close_all([mesh, ghost, hub])


async def test_hosting_an_agent_that_is_not_a_member_is_refused():
    hub, _ = await open_hub()
    try:
        sets, scores, target = random_problem(2)
        agents, _ = build_hosted_agents([1, 2], {1: (sets[0], scores[0])}, PARAMS, target)
        with pytest.raises(ValueError, match="not members"):
            MeshBus(hub, KeySpace("x"), agents, [2, 3])
    finally:
        await hub.close()
