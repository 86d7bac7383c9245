"""COHDA over real Zenoh sessions on loopback: the selections, step by step, of the one-process
run, whatever the grouping of agents into sessions; a hostile publication dropped and counted."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from meshkit import close_all, open_hub, open_peer, random_problem, total_drops

from swarmsense.agents.cohda import cohda_steppers, run_cohda
from swarmsense.agents.cohda_bus import CohdaBus
from swarmsense.agents.mesh_bus import RoundConfig
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace


async def _cohda_round(members, groups, problem, seed, hostile=None):
    sets, energy, target = problem
    hub, endpoints = await open_hub()
    meshes = [await open_peer(endpoints) for _ in groups]
    keys = KeySpace("cohdaround")
    hosted = dict(zip(members, zip(sets, energy, strict=True), strict=True))
    try:
        buses = [
            CohdaBus(mesh, keys, cohda_steppers(members, {m: hosted[m] for m in group}, target, seed), members,
                     RoundConfig(step_timeout=5))
            for mesh, group in zip(meshes, groups, strict=True)
        ]  # fmt: skip
        early = [asyncio.create_task(b.run()) for b in buses[:1]]
        if hostile is not None:  # (the first bus waits for the others: the attack is queued before they join)
            await asyncio.sleep(0.3)
            await hostile(hub, keys)
        reports = await asyncio.gather(*early, *(b.run() for b in buses[1:]))
        steppers = {s.agent: s for b in buses for s in b.steppers.values()}
        return steppers, reports
    finally:
        await close_all([*meshes, hub])


@pytest.mark.parametrize(
    "groups",
    [[[k] for k in range(1, 9)], [[1, 2, 3], [4, 5], [6, 7, 8]], [list(range(1, 9))]],
    ids=["one-agent-per-session", "three-sessions", "one-session"],
)
async def test_cohda_over_the_mesh_chooses_step_by_step_as_in_one_process(groups):
    members = list(range(1, 9))
    problem = random_problem(len(members), plans=6, dim=10, seed=3, ties=True)
    expected = run_cohda(*problem, members, seed=5)
    steppers, reports = await _cohda_round(members, groups, problem, seed=5)
    assert expected.agreed and len(expected.steps) > 3
    assert [steppers[m].selected for m in members] == expected.selection
    assert [[steppers[m].choices[t] for m in members] for t in range(len(expected.steps))] == expected.steps
    assert {s.step for s in steppers.values()} == {len(expected.steps) - 1}  # (all stop at one step)
    assert total_drops(reports) == {}
    assert len({s.cohda.best for s in steppers.values()}) == 1


async def test_a_hostile_cohda_publication_is_dropped_and_counted():
    members = list(range(1, 6))
    problem = random_problem(len(members), plans=4, dim=6, seed=1)

    async def hostile(hub, keys):
        neighbour_of_1 = keys.cohda(1, 2)
        bad = [
            {"latest": 0, "message": {"known": [[2, 0, 0, b"\x00" * 5, 1.0]], "best": {}}},  # a short plan
            {"latest": "x", "message": None},
            {"latest": 0, "message": None, "extra": 1},
        ]
        for body in bad:
            hub.put(neighbour_of_1, pack("cohdaround", 1, 0, 2, body))
        hub.put(neighbour_of_1, pack("cohdaround", 1, 0, 3, {"latest": 0, "message": None}))  # spoofed sender
        hub.put(neighbour_of_1, pack("cohdaround", 1, 9, 2, {"latest": 0, "message": None}))  # a step ahead

    expected = run_cohda(*problem, members, seed=2)
    steppers, reports = await _cohda_round(members, [members[:2], members[2:]], problem, 2, hostile)
    assert [steppers[m].selected for m in members] == expected.selection
    drops = total_drops(reports)
    assert drops.get("invalid-body", 0) >= 3 and drops.get("sender-mismatch", 0) >= 1
    assert drops.get("protocol", 0) >= 1  # (the step ahead, at agent 1: the later bus subscribes after it)


def test_a_message_naming_strangers_twice_or_a_plan_the_agent_lacks_is_refused():
    from swarmsense.agents.cohda import Best, Message, Publication, StepError

    members = [1, 2, 3, 4, 5]
    problem = random_problem(len(members), plans=4, dim=6, seed=1)
    hosted = dict(zip(members, zip(problem[0], problem[1], strict=True), strict=True))
    [one] = cohda_steppers(members, {1: hosted[1]}, problem[2], seed=2)
    sender = one.cohda.neighbours[0]
    one.start()
    for selection in (((sender, 0), (sender, 1)), ((1, 99),), ((77, 0),)):
        forged = Message(sender, (), Best(selection, (0.0, 0.0), sender))
        with pytest.raises(StepError):
            one.receive(Publication(0, sender, forged, 0))
    with pytest.raises(StepError, match="ahead"):
        one.receive(Publication(2, sender, None, 0))
    with pytest.raises(StepError, match="says step 5 was busy"):
        one.receive(Publication(0, sender, None, 5))
    honest = Message(sender, (), Best(((1, 3), (sender, 0)), (1.0, 2.0), sender))
    assert one.receive(Publication(0, sender, honest, 0)) == []  # (taken: it waits for its other neighbours)
    with pytest.raises(StepError, match="second"):
        one.receive(Publication(0, sender, None, 0))


def test_a_round_too_large_for_one_message_is_refused_at_once():
    from swarmsense.agents.cohda_wire import check_fits

    check_fits(10, 100)
    with pytest.raises(ValueError, match=r"400 agents x 100 cells is ~\d+ kB, over the mesh's 256 kB"):
        check_fits(400, 100)


def test_every_agent_stops_agreed_at_one_step_on_any_graph_and_alone():
    for seed in range(6):
        members = list(range(1, 12))
        problem = random_problem(len(members), plans=5, dim=8, seed=seed)
        done = run_cohda(*problem, members, seed)  # (its steps table is every agent's choices, zipped strictly)
        assert done.agreed and len(done.steps) > 2
    sets, energy, target = random_problem(1, plans=5, dim=8, seed=9)
    alone = run_cohda(sets, energy, target, [4], seed=1)  # (no neighbours: it decides on its own)
    shortfall = np.maximum(0, target - sets[0]).sum(axis=1)
    assert alone.agreed and alone.messages == 0 and shortfall[alone.selection[0]] == shortfall.min()
