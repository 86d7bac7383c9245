"""The mesh layer on its own: envelope codec, key-space, configuration, bridge, membership."""

from __future__ import annotations

import asyncio
import json
import time

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from meshkit import open_hub, open_peer
from worlds import LOOPBACK, LOOPBACK_ANY

from swarmsense.transport.bridge import Mesh
from swarmsense.transport.config import DEFAULT_LEASE_MS, RECONNECT_RETRY, MeshConfig, MeshConfigError
from swarmsense.transport.envelope import MAX_PAYLOAD, Envelope, EnvelopeError, decode, encode, pack
from swarmsense.transport.keys import Key, KeySpace, agent_of, parse
from swarmsense.transport.membership import CONFIRM_S, Membership

msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=40),
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.dictionaries(st.text(max_size=8) | st.integers(-(2**63), 2**63 - 1), inner, max_size=5)
    ),
    max_leaves=20,
)


def test_an_envelope_survives_the_round_trip():
    envelope = Envelope(mission="paper", run=2, iteration=7, sender=4, body={"x": b"\x00" * 8, "n": 3})
    assert decode(encode(envelope)) == envelope
    assert decode(pack("paper", 2, 7, 4, {"x": b"\x00" * 8, "n": 3})) == envelope


@pytest.mark.parametrize(
    ("data", "reason", "where"),
    [
        ({"version": 2, "mission": "m", "run": 1, "iteration": 0, "sender": 1, "body": {}}, "invalid", "version"),
        ({"version": 1, "mission": "m", "run": True, "iteration": 0, "sender": 1, "body": {}}, "invalid", "run"),
        ({"version": 1, "mission": "m", "run": 1, "iteration": -1, "sender": 1, "body": {}}, "invalid", "iteration"),
        ({"version": 1, "mission": "m", "run": 1, "iteration": 0, "body": {}}, "invalid", "sender"),
        ({"version": 1, "mission": "m", "run": 1, "iteration": 0, "sender": 1, "body": [1]}, "invalid", "body"),
        ([1, 2, 3], "invalid", "not a map"),
    ],
)
def test_a_malformed_envelope_is_refused_with_the_field_named(data, reason, where):
    with pytest.raises(EnvelopeError) as caught:
        decode(msgpack.packb(data))
    assert caught.value.reason == reason
    assert where in str(caught.value)


def test_undecodable_and_oversize_payloads_are_refused():
    with pytest.raises(EnvelopeError, match="undecodable"):
        decode(b"\xc1")
    with pytest.raises(EnvelopeError, match="oversize"):
        decode(b"\x00" * (MAX_PAYLOAD + 1))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200) | msgpack_values.map(lambda v: msgpack.packb(v, use_bin_type=True)))
def test_no_payload_makes_decode_raise_anything_but_an_envelope_error(payload):
    try:
        decode(payload)
    except EnvelopeError as exc:
        assert exc.reason in {"undecodable", "invalid", "oversize"}


def test_keys_carry_the_publishers_id_and_parse_strictly():
    keys = KeySpace("paper")
    assert keys.up(3, 7) == "swarmsense/paper/epos/3/up/7"
    assert keys.down(3, 9) == "swarmsense/paper/epos/3/down/9"
    assert keys.alive(4) == "swarmsense/paper/alive/4"
    assert keys.plan(4) == "swarmsense/paper/drone/4/plan"
    assert agent_of(keys.done(1, 12)) == 12
    assert agent_of(keys.telemetry(5)) == 5
    assert parse(keys.up(3, 7)) == Key("paper", "up", 7, 3)
    assert parse(keys.airspace(2)) == Key("paper", "airspace", 2)
    assert parse(keys.control) == Key("paper", "control")
    for bad in (
        "swarmsense/paper/alive/x",
        "swarmsense/paper/alive/-1",
        "swarmsense/paper/drone/3/secrets",
        "swarmsense/paper/epos/x/up/3",
        "other/paper/alive/3",
        "swarmsense/paper",
        "swarmsense/pa per/control",
        "swarmsense/paper/alive/1234567890",
        "swarmsense/paper/control/3",
    ):
        assert parse(bad) is None, bad
        assert agent_of(bad) is None, bad
    with pytest.raises(ValueError, match="key chunk"):
        KeySpace("a/b")


def test_a_bad_zenoh_setting_names_the_key():
    with pytest.raises(MeshConfigError, match="no/such/key"):
        MeshConfig(settings={"no/such/key": 1}).to_zenoh()


def test_a_zenoh_config_file_is_read_and_explicit_endpoints_win(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text(f'{{ mode: "peer", connect: {{ endpoints: ["tcp/{LOOPBACK}:9"] }} }}', encoding="utf-8")
    config = MeshConfig(config_file=path, listen=(LOOPBACK_ANY,)).to_zenoh()
    assert f'"tcp/{LOOPBACK}:9"' in config.get_json("connect/endpoints")
    assert config.get_json("transport/link/tx/lease") == str(DEFAULT_LEASE_MS)
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("transport/shared_memory/enabled") == "false"
    assert json.loads(config.get_json("connect/retry"))["period_init_ms"] == RECONNECT_RETRY["period_init_ms"]
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ", encoding="utf-8")
    with pytest.raises(MeshConfigError, match=r"broken\.json5"):
        MeshConfig(config_file=broken).to_zenoh()


async def test_samples_cross_sessions_through_the_bridge_in_order():
    hub, endpoints = await open_hub()
    peer = await open_peer(endpoints)
    try:
        inbox = hub.inbox()
        hub.subscribe("test/bridge/*", inbox)
        publisher = peer.publisher("test/bridge/1")
        assert await peer.wait_matching([publisher], 5.0) == []
        for k in range(50):
            publisher.put(bytes([k]))
        got = [await inbox.get(5.0) for _ in range(50)]
        assert got == [("test/bridge/1", bytes([k])) for k in range(50)]
        with pytest.raises(TimeoutError):
            await inbox.get(0.05)
    finally:
        assert await peer.close()
        assert await hub.close()


def zenoh_shared_memory_mapped() -> bool:
    """Whether this process maps a Zenoh shared-memory pool (``/dev/shm/<id>.zenoh``)."""
    with open("/proc/self/maps", encoding="utf-8") as maps:
        return any(line.rstrip().endswith(".zenoh") for line in maps)


async def test_large_payloads_go_over_the_link_never_through_shared_memory():
    """Zenoh would put these in shared memory (3072 bytes and more, both ends on one host), where a
    busy receiver loses them silently; the mesh turns that off, and they cross as plain bytes."""
    hub, endpoints = await open_hub()
    peer = await open_peer(endpoints)
    try:
        inbox = hub.inbox()
        hub.subscribe("test/large/*", inbox)
        publisher = peer.publisher("test/large/1")
        assert await peer.wait_matching([publisher], 5.0) == []
        sizes = [3072, 5000, 60 * 1024]
        for size in sizes:
            publisher.put(bytes(size))
            peer.put("test/large/2", b"x" * size)
        got = sorted(len(value) for _, value in [await inbox.get(5.0) for _ in range(2 * len(sizes))])
        assert got == sorted(sizes * 2)
        assert not zenoh_shared_memory_mapped()
    finally:
        assert await peer.close()
        assert await hub.close()


async def test_liveliness_reports_tokens_present_before_and_gone_after():
    hub, endpoints = await open_hub()
    peer = await open_peer(endpoints)
    try:
        peer.declare_token("test/alive/7")
        await asyncio.sleep(0.1)
        inbox = hub.inbox()
        hub.watch_liveliness("test/alive/*", inbox)
        assert await inbox.get(5.0) == ("test/alive/7", True)
        await peer.close()
        assert await inbox.get(5.0) == ("test/alive/7", False)
    finally:
        await peer.close()
        await hub.close()


async def test_opening_a_session_on_a_bad_endpoint_fails_clearly():
    from swarmsense.transport.bridge import MeshError

    with pytest.raises((MeshError, MeshConfigError)):
        await Mesh.open(MeshConfig(listen=("tcp/not-an-address:x",)))


def test_membership_tells_expected_members_from_strangers():
    members = Membership.of([1, 2, 3])
    assert members.update("swarmsense/m/alive/1", True) == (1, True)
    assert members.update("swarmsense/m/alive/9", True) is None
    assert members.strangers == {9}
    members.update("swarmsense/m/alive/2", True)
    assert not members.complete and members.missing == [3]
    members.update("swarmsense/m/alive/3", True)
    assert members.complete and members.complete_at is not None
    assert members.update("swarmsense/m/alive/2", False) == (2, False)
    assert members.missing == [2] and members.all_seen and 2 in members.departed


def test_a_vanished_member_is_a_suspect_until_its_confirmation_runs_out():
    members = Membership.of([1, 2, 3])
    for k in (1, 2, 3):
        members.update(f"swarmsense/m/alive/{k}", True)
    members.update("swarmsense/m/alive/2", False)
    vanished = members.suspects[2]
    assert members.due(vanished + CONFIRM_S / 2) == [] and members.next_due() == vanished + CONFIRM_S
    assert members.due(vanished + CONFIRM_S) == [2]
    # Back in time: it was only slow, not a departure.
    members.update("swarmsense/m/alive/2", True)
    assert members.suspects == {} and members.returned == 1 and members.due(vanished + 10) == []
    assert 0 < members.away_s < time.monotonic() - vanished + 1e-6  # how long it was away, kept
    assert members.next_due() is None and members.complete
    # A repeated vanish event of an absent member does not restart its confirmation.
    members.update("swarmsense/m/alive/3", False)
    first = members.suspects[3]
    members.update("swarmsense/m/alive/3", False)
    assert members.suspects[3] == first


@pytest.mark.slow  # (real timers: a departure's 1 s confirmation, twice)
async def test_the_flight_monitor_replans_only_for_a_token_that_stays_away(monkeypatch):
    from swarmsense.mission.swarm import monitor as monitor_module
    from swarmsense.mission.swarm.monitor import MissionMonitor

    confirm_s = 1.0  # (the real one is 2 s: the same test, faster)
    monkeypatch.setattr(monitor_module, "CONFIRM_S", confirm_s)
    keys = KeySpace("m")
    monitor = MissionMonitor(keys, [1, 2, 3], cells=4)
    monitor.start_round(1, [1, 2, 3], max_airborne=1)
    monitor.feed(keys.alive(2), False)
    await asyncio.sleep(confirm_s / 2)
    monitor.feed(keys.alive(2), True)  # back within the confirmation
    await asyncio.sleep(confirm_s)
    assert monitor.trigger is None and monitor.failed == set() and monitor.returned == 1
    monitor.feed(keys.alive(3), False)
    await asyncio.sleep(confirm_s / 2)
    assert monitor.trigger is None  # still a suspect
    await asyncio.sleep(confirm_s / 2 + 0.1)
    assert monitor.failed == {3} and monitor.departed == {3}
    assert monitor.trigger == "run 1: agent 3 left the mesh during the flights"


async def test_an_event_of_a_round_not_begun_here_counts_once_it_begins():
    """An agent that planned first may skip (or take off) before this one's round begins: the
    event is kept, not dropped, or that drone would never count as finished here."""
    from swarmsense.mission.swarm.monitor import MissionMonitor

    keys = KeySpace("m")
    monitor = MissionMonitor(keys, [1, 2, 3], cells=4)
    monitor.start_round(1, [1, 2, 3], max_airborne=1)
    monitor.feed(keys.event(2), pack("m", 2, 0, 2, {"kind": "skipped", "time_s": 0.0}))
    monitor.feed(keys.event(3), pack("m", 3, 0, 3, {"kind": "takeoff", "time_s": 0.0}))
    assert monitor.finished == set()  # (round 1 here)
    monitor.start_round(2, [1, 2, 3], max_airborne=1)
    assert monitor.finished == {2} and monitor.airborne == set()
    monitor.start_round(3, [1, 3], max_airborne=1)
    assert monitor.airborne == {3}


def test_the_same_host_like_fault_a_third_round_in_a_row_does_not_re_plan():
    """Two rounds re-planned for drones that did not answer in time: a third such failure is the
    host's, not the fleet's; it is noted (``cascades``) and the others fly on. Another kind of
    fault (a battery reserve) still re-plans, and one timeout after it starts the count anew."""
    from swarmsense.mission.swarm.monitor import MissionMonitor, cascading, fault_kind

    assert fault_kind("run 2: drone 4 failed: drone 4: no reply to 'tof?'") == "timeout"
    assert fault_kind("run 3: drone 13 failed: drone 13: 'go 32 3 0 10' refused: 'error busy'") == "refused"
    assert fault_kind("run 2: drone 16 landed at its battery reserve") == "reserve"
    assert fault_kind("run 1: agent 3 left the mesh during the flights") == "departure"
    assert not cascading(["timeout"], "timeout") and cascading(["reserve", "timeout", "timeout"], "timeout")
    assert not cascading(["timeout", "timeout"], "reserve") and not cascading(["reserve", "reserve"], "reserve")
    keys = KeySpace("m")
    monitor = MissionMonitor(keys, [1, 2, 3, 4, 5], cells=4)
    for run, drone in ((1, 1), (2, 2), (3, 3)):
        monitor.start_round(run, [1, 2, 3, 4, 5], max_airborne=5)
        failure = {"kind": "failure", "time_s": 1.0, "reason": f"drone {drone}: no reply to 'battery?'"}
        monitor.feed(keys.event(drone), pack("m", run, 0, drone, failure))
    assert monitor.trigger is None and monitor.trigger_kinds == ["timeout", "timeout"]
    said = "run 3: drone 3 failed: drone 3: no reply to 'battery?'"
    assert monitor.cascades == [{"run": 3, "kind": "timeout", "reason": said}]
    assert not monitor.gate.stopped  # the drones waiting for their turn still fly
    reserve = {"kind": "landed", "time_s": 2.0, "reason": "battery reserve"}
    monitor.feed(keys.event(4), pack("m", 3, 0, 4, reserve))
    assert monitor.trigger == "run 3: drone 4 landed at its battery reserve"
    assert monitor.trigger_kinds == ["timeout", "timeout", "reserve"]


def test_a_drone_that_lost_its_position_flies_no_more_and_its_cells_are_re_planned():
    """Chaos seed 5071: drone 4 lost its video, found no fix and landed where it was, up to 42 cm
    from where it believed; the next round planned it from its belief, and its takeoff met drone 7
    passing over at 20.7 cm. Such a drone is out of the mission, as one landed at its reserve."""
    from swarmsense.mission.swarm.monitor import MissionMonitor

    keys = KeySpace("m")
    monitor = MissionMonitor(keys, [1, 2, 3], cells=4)
    monitor.start_round(1, [1, 2, 3], max_airborne=3)
    lost = {"kind": "landed", "time_s": 130.1, "reason": "position lost: no fix at cell 13 in 3 looks, 42 cm uncertain"}
    monitor.feed(keys.event(2), pack("m", 1, 0, 2, lost))
    assert 2 in monitor.failed
    assert monitor.trigger == "run 1: drone 2 lost its position and landed where it is"
    landed = {"kind": "landed", "time_s": 90.0, "reason": None}  # a trip's own end: flies again if needed
    monitor.feed(keys.event(3), pack("m", 1, 0, 3, landed))
    assert 3 not in monitor.failed


async def test_a_drone_that_ended_its_round_holding_stays_a_member_whatever_its_failsafe_did_since():
    """Its hold's failsafe landing (the battery reserve) reaches its own agent first and the others
    later: counted by some agents only, it split the next round's members."""
    from swarmsense.mission.swarm.monitor import MissionMonitor

    keys = KeySpace("m")
    early, late = MissionMonitor(keys, [1, 2, 3], cells=4), MissionMonitor(keys, [1, 2, 3], cells=4)
    for monitor in (early, late):
        monitor.start_round(1, [1, 2, 3], max_airborne=1)
        monitor.feed(keys.event(1), pack("m", 1, 0, 1, {"kind": "landed", "time_s": 9.0}))
        monitor.feed(keys.event(2), pack("m", 1, 0, 2, {"kind": "failure", "time_s": 3.0, "reason": "no reply"}))
        monitor.feed(keys.event(3), pack("m", 1, 0, 3, {"kind": "holding", "time_s": 5.0}))
    early.feed(keys.event(3), pack("m", 1, 0, 3, {"kind": "landed", "time_s": 7.0, "reason": "battery reserve"}))
    assert 3 in early.failed and 3 not in late.failed
    assert early.usable({1, 2, 3}) == late.usable({1, 2, 3}) == [1, 3]  # (2 failed in the round: out)
    early.start_round(2, [1, 3], max_airborne=1)
    assert early.usable({1, 2, 3}) == [1]  # (next round: its landing counts)
