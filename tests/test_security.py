"""The security profile against a real router: mutual TLS, user/password and access control.

A router runs in the test from the generated ``router.json5`` (listening on an ephemeral
loopback TLS port); agents and the operator connect with their generated files.
"""

from __future__ import annotations

import asyncio
import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from meshkit import write_mission
from worlds import LOOPBACK

from swarmsense.transport.bridge import Mesh, MeshError
from swarmsense.transport.config import MeshConfig
from swarmsense.transport.envelope import decode, pack
from swarmsense.transport.keys import KeySpace
from swarmsense.transport.security import Reach, write_profile

KEYS = KeySpace("secure")


@pytest.fixture
async def secured(tmp_path: Path):
    """The profile for agents 1-3, and a router from it; yields (profile, router endpoint)."""
    profile = write_profile(
        tmp_path / "profile", KEYS, [1, 2, 3], Reach([LOOPBACK], [f"tls/{LOOPBACK}:7447"], [f"tls/{LOOPBACK}:0"])
    )
    router = await Mesh.open(MeshConfig(mode="router", config_file=profile.config("router"), admin_space=True))
    endpoint = (await router.locators())[0]
    try:
        yield profile, endpoint
    finally:
        await router.close()


def _json5(path: Path) -> dict:
    """A generated file: JSON after its ``//`` comment lines."""
    return json.loads("".join(line for line in path.read_text().splitlines(True) if not line.startswith("//")))


async def _client(profile, endpoint: str, name: str, **settings) -> Mesh:
    config = MeshConfig(mode="client", connect=(endpoint,), config_file=profile.config(name), settings=settings)
    return await Mesh.open(config, timeout=10.0)


async def _received(inbox, seconds: float = 1.0) -> list[tuple[str, dict]]:
    """Everything that arrives within ``seconds``: (key, envelope body)."""
    await asyncio.sleep(seconds)
    items = []
    while (item := inbox.get_nowait()) is not None:
        key, value = item
        items.append((key, value if isinstance(value, bool) else decode(value).body))
    return items


def test_the_profile_has_every_file_and_keeps_secrets_private(tmp_path):
    reach = Reach(["10.0.0.1", "site-a.lab"], ["tls/site-a.lab:7447"], [])
    profile = write_profile(tmp_path / "p", KEYS, [1, 2], reach)
    names = {p.name for p in profile.folder.iterdir()}
    assert {"ca.pem", "router.json5", "operator.json5", "agent-1.json5", "agent-2.json5", "users.txt"} <= names
    for secret in ("router-key.pem", "agent-1-key.pem", "users.txt", "agent-2.json5", "router.json5"):
        assert stat.S_IMODE((profile.folder / secret).stat().st_mode) == 0o600, secret
    router = _json5(profile.config("router"))
    assert router["transport"]["link"]["protocols"] == ["tls"]  # plain TCP is off
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    assert router["access_control"]["default_permission"] == "deny"
    users = (profile.folder / "users.txt").read_text().split()
    assert sorted(u.split(":")[0] for u in users) == ["agent-1", "agent-2", "operator", "router"]
    assert len({u.split(":")[1] for u in users}) == 4  # a password of its own each


async def test_a_client_without_a_certificate_cannot_connect(secured):
    profile, endpoint = secured
    with pytest.raises(MeshError):
        await _client(
            profile, endpoint, "agent-1",
            **{"transport/link/tls/connect_certificate": None, "transport/link/tls/connect_private_key": None},
        )  # fmt: skip


@pytest.mark.slow  # (real timers: a second for the refused link)
async def test_a_peer_without_a_certificate_gets_no_link_while_one_with_its_certificate_does(secured):
    profile, endpoint = secured
    tls_only = {"transport/link/protocols": ["tls"], "transport/link/tls/root_ca_certificate": str(profile.ca)}
    try:
        stranger = await Mesh.open(MeshConfig(mode="peer", connect=(endpoint,), settings=tls_only), timeout=10.0)
    except MeshError:
        stranger = None  # refused outright: as good
    agent = await Mesh.open(
        MeshConfig(mode="peer", connect=(endpoint,), config_file=profile.config("agent-1")), timeout=10.0
    )
    try:
        await asyncio.sleep(1.0)
        assert len(list(agent.session.info.routers_zid())) == 1  # the same router takes a certified peer
        if stranger is not None:
            assert list(stranger.session.info.routers_zid()) == [] and list(stranger.session.info.peers_zid()) == []
    finally:
        await agent.close()
        if stranger is not None:
            await stranger.close()


async def test_a_wrong_password_is_refused(secured):
    profile, endpoint = secured
    with pytest.raises(MeshError):
        await _client(profile, endpoint, "agent-1", **{"transport/auth/usrpwd/password": "guessed"})


async def test_plain_tcp_is_not_served(secured):
    _, endpoint = secured
    plain = endpoint.replace("tls/", "tcp/")
    with pytest.raises(MeshError):
        await Mesh.open(MeshConfig(mode="client", connect=(plain,)), timeout=10.0)


@pytest.mark.slow  # (real timers: waits for what must not arrive)
async def test_an_agent_publishes_only_its_own_keys_and_only_the_operator_controls(secured):
    profile, endpoint = secured
    one = await _client(profile, endpoint, "agent-1")
    two = await _client(profile, endpoint, "agent-2")
    operator = await _client(profile, endpoint, "operator")
    try:
        inbox = two.inbox()
        frames = two.inbox()  # an agent has no use for the others' pictures: not served to it
        two.subscribe(f"{KEYS.root}/drone/*/frame", frames)
        for key in ("telemetry", "event", "airspace"):
            two.subscribe(f"{KEYS.root}/drone/*/{key}", inbox)
        two.subscribe(f"{KEYS.root}/epos/**", inbox)
        two.subscribe(KEYS.control, inbox)
        two.watch_liveliness(KEYS.alive_all, inbox)
        watched = operator.inbox()
        operator.subscribe(f"{KEYS.root}/**", watched)
        await asyncio.sleep(0.5)  # the subscriptions reach the router
        tokens = [one.session.liveliness().declare_token(KEYS.alive(a)) for a in (1, 2)]
        for key, body in (
            (KEYS.telemetry(1), {"own": "telemetry"}),
            (KEYS.telemetry(2), {"spoofed": "telemetry"}),
            (KEYS.up(1, 1), {"own": "up"}),
            (KEYS.up(1, 2), {"spoofed": "up"}),
            (KEYS.down(1, 2), {"spoofed": "down"}),
            (KEYS.event(2), {"spoofed": "event"}),
            (KEYS.airspace(1), {"own": "airspace"}),
            (KEYS.airspace(2), {"spoofed": "airspace"}),  # a forged claim could hold every drone up
            (KEYS.frame(1), {"own": "frame", "jpeg": b"\xff\xd8"}),
            (KEYS.frame(2), {"spoofed": "frame", "jpeg": b"\xff\xd8"}),
            (KEYS.control, {"command": "land-all", "from": "agent 1"}),
        ):
            one.put(key, pack(KEYS.mission, 1, 0, 1, body))
        operator.put(KEYS.control, pack(KEYS.mission, 0, 0, 0, {"command": "replan", "from": "operator"}))
        got = await _received(inbox)
        seen = await _received(watched, 0.1)
        assert (KEYS.telemetry(1), {"own": "telemetry"}) in got and (KEYS.up(1, 1), {"own": "up"}) in got
        assert (KEYS.airspace(1), {"own": "airspace"}) in got
        assert not [body for _, body in got + seen if isinstance(body, dict) and "spoofed" in body]
        assert [body for key, body in got if key == KEYS.control] == [{"command": "replan", "from": "operator"}]
        assert (KEYS.alive(1), True) in got and (KEYS.alive(2), True) not in got  # nor a token of another
        assert {key for key, _ in seen} >= {KEYS.telemetry(1), KEYS.up(1, 1), KEYS.frame(1)}  # all that is allowed
        assert await _received(frames, 0.1) == []
        del tokens
    finally:
        await asyncio.gather(one.close(), two.close(), operator.close())


@pytest.mark.slow
def test_deploy_secure_writes_a_profile_for_the_mission_fleet(tmp_path):
    mission = write_mission(tmp_path, drones=3, mission_id="labsite")
    out = tmp_path / "secure"
    done = subprocess.run(
        [sys.executable, "-m", "swarmsense", "deploy", "secure", str(mission), "--out", str(out),
         "--router-host", "10.0.0.1", "--connect", "tls/10.0.0.1:7447"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.glob("agent-*.json5")) == ["agent-1.json5", "agent-2.json5", "agent-3.json5"]
    agent = _json5(out / "agent-2.json5")
    assert agent["connect"]["endpoints"] == ["tls/10.0.0.1:7447"] and agent["mode"] == "client"
    assert agent["transport"]["auth"]["usrpwd"]["user"] == "agent-2"
    policy = _json5(out / "router.json5")["access_control"]
    assert {s["id"] for s in policy["subjects"]} == {"router", "operator", "agent-1", "agent-2", "agent-3"}
    refused = subprocess.run(
        [sys.executable, "-m", "swarmsense", "deploy", "secure", str(tmp_path / "missing.toml"), "--out", str(out)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert refused.returncode == 2 and "missing.toml" in refused.stderr


def test_a_config_file_s_mode_holds_unless_mode_is_given(tmp_path):
    from swarmsense.mission.cli import build_parser
    from swarmsense.mission.cli.common import mesh_config_from

    profile = write_profile(tmp_path / "p", KEYS, [1], Reach([LOOPBACK], [f"tls/{LOOPBACK}:7447"], []))
    parser = build_parser()
    agent = ["agent", "m.toml", "--drone", "1", "--config", str(profile.config("agent-1"))]
    assert mesh_config_from(parser.parse_args(agent)).mode == "client"  # the file says client
    assert mesh_config_from(parser.parse_args([*agent, "--mode", "peer"])).mode == "peer"  # the flag wins
    assert mesh_config_from(parser.parse_args(["agent", "m.toml", "--drone", "1"])).mode == "peer"  # no file
