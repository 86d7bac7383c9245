"""An agent's folder over the mesh into a recording, and back out: ``report --recording``.

Real Zenoh sessions on loopback carry the agent's records feed to a recorder; the folder
written back from the MCAP file must be the agent's own, byte for byte, and a lost piece
must show as a hole (and be filled by the agent's last sweep).
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from meshkit import open_hub, open_peer

from swarmsense.mission.live.mcap_recording import McapRecorder
from swarmsense.mission.live.rebuild import RebuildError, write_agent_folders
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.records import RecordWriter, agent_dir
from swarmsense.mission.swarm.records_feed import BATCH_BYTES, RecordsFeed
from swarmsense.transport.keys import KeySpace

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"


async def _feed_into_recording(tmp_path: Path, lose: set[int], sweep: bool) -> tuple[Path, Path, RecordsFeed]:
    """Agent 3 writes ~150 kB of records (lines longer than the envelope's 1 kB text cap, one
    longer than a whole batch) and a plans file; a recorder takes its batches but those in ``lose``."""
    mission = load_mission(EXAMPLE)
    keys = KeySpace(mission.mission.id)
    agent_side = tmp_path / "site" / "agents"
    folder = agent_dir(agent_side, 3)
    folder.mkdir(parents=True)
    (folder / "plans.json").write_text(json.dumps({"plans": list(range(400))}), encoding="utf-8")
    feed = RecordsFeed(keys, 3, folder)
    writer = RecordWriter(folder / "records.jsonl", tee=feed.line)
    writer.write("planned", run=1, seed=7)  # before the mesh is open: kept for it
    hub, locators = await open_hub()
    agent = await open_peer(locators)
    cloud = await open_peer(locators)
    recording = tmp_path / "cloud" / "recording.mcap"
    recorder = McapRecorder(recording, mission.mission.id)
    inbox = cloud.inbox()
    cloud.subscribe(f"{keys.root}/drone/*/records", inbox)
    try:
        await asyncio.sleep(0.5)  # the subscription reaches the agent's session
        feed.mesh = agent
        for i in range(120):
            writer.write("iteration", run=1, t=i, global_response=[0.1 * i] * 120)  # ~1.5 kB each
            if i % 40 == 39:
                feed.flush()
        writer.write("flight", run=1, visits=[{"cell": c, "note": "x" * 500} for c in range(140)])  # > a batch
        feed.flush()
        if sweep:
            feed.sweep()
        seen = 0
        expected = feed.seq
        for _ in range(200):  # bounded: 10 s
            if seen == expected:
                break
            try:
                key, value = await inbox.get(0.05)
            except TimeoutError:
                continue
            if seen not in lose:
                recorder.add(key, value)
            seen += 1
        assert seen == expected, f"{seen} of {expected} batches arrived"
    finally:
        recorder.close()
        writer.close()
        for mesh in (agent, cloud, hub):
            await mesh.close()
    return recording, folder, feed


async def test_an_agents_folder_comes_back_from_the_recording_byte_for_byte(tmp_path):
    recording, folder, feed = await _feed_into_recording(tmp_path, lose=set(), sweep=False)
    assert feed.seq >= 4  # three flushes, and the flight line alone took more than one batch
    out = tmp_path / "cloud"
    done = write_agent_folders(recording, out, load_mission(EXAMPLE))
    assert done.agents == [3] and not done.missing
    rebuilt = agent_dir(out / "agents", 3)
    assert (rebuilt / "records.jsonl").read_bytes() == (folder / "records.jsonl").read_bytes()
    assert (rebuilt / "plans.json").read_text() == (folder / "plans.json").read_text()
    assert len((folder / "records.jsonl").read_bytes()) > 2 * BATCH_BYTES
    # Records already in the folder are the truth: a second rebuild keeps them.
    (rebuilt / "records.jsonl").write_text('{"event": "local"}\n', encoding="utf-8")
    again = write_agent_folders(recording, out, load_mission(EXAMPLE))
    assert again.kept == [3] and (rebuilt / "records.jsonl").read_text() == '{"event": "local"}\n'


async def test_a_lost_batch_is_a_named_hole_and_the_agents_last_sweep_fills_it(tmp_path):
    recording, folder, _ = await _feed_into_recording(tmp_path / "lost", lose={1}, sweep=False)
    out = tmp_path / "lost" / "cloud"
    done = write_agent_folders(recording, out, load_mission(EXAMPLE))
    original = (folder / "records.jsonl").read_bytes()
    [(start, end)] = done.missing[3]
    assert 0 < start < end < len(original)
    assert any(f"bytes {start}-{end}" in line for line in done.lines())
    rebuilt = (agent_dir(out / "agents", 3) / "records.jsonl").read_bytes()
    assert rebuilt == original[:start] + original[end:]  # the lines around the hole, whole

    recording, folder, _ = await _feed_into_recording(tmp_path / "swept", lose={1}, sweep=True)
    out = tmp_path / "swept" / "cloud"
    done = write_agent_folders(recording, out, load_mission(EXAMPLE))
    assert not done.missing
    rebuilt = (agent_dir(out / "agents", 3) / "records.jsonl").read_bytes()
    assert rebuilt == (folder / "records.jsonl").read_bytes()


def test_a_recording_without_the_missions_records_is_a_clear_error(tmp_path):
    mission = load_mission(EXAMPLE)
    with pytest.raises(RebuildError, match="MCAP"):
        write_agent_folders(tmp_path / "cloud.jsonl", tmp_path, mission)
    recording = tmp_path / "other.mcap"
    McapRecorder(recording, "other").close()
    with pytest.raises(RebuildError, match="no agents' records of mission 'paper'"):
        write_agent_folders(recording, tmp_path, mission)
