"""McapIndex, the generic part of the reader: its public API on a finished file, a file cut short, a file
that is not an MCAP, and an MCAP with no OBEYED metadata at all."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import synthetic_episode as synth
from mcap.writer import Writer

from obeyed_core.record import EpisodeReader, EpisodeRecorder
from obeyed_core.record.mcap_index import CorruptMcap, McapIndex


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synth.write_episode(tmp_path_factory.mktemp("idx") / "ep.mcap", n=6)


def test_public_api_on_a_finished_file(episode: Path) -> None:
    with McapIndex(episode) as idx, EpisodeReader(episode) as ep:
        assert idx.status == "ok" and idx.problems == [] and idx.topics == ep.topics
        times = idx.log_times("/joint_states")
        assert len(times) == 6 and list(times) == sorted(times) and list(times) == list(ep.step_times)
        lt = int(times[2])
        assert idx.message("/joint_states", lt) == json.loads(idx.raw("/joint_states", lt) or b"")
        assert idx.message("/joint_states", lt) == ep.step_message("/joint_states", 2)
        assert idx.raw("/joint_states", lt + 1) is None and idx.raw("/nosuch", lt) is None
        assert len(idx.log_times("/nosuch")) == 0
        picked = list(idx.iter_topic("/joint_states", {int(times[1]), int(times[4])}))
        assert [t for t, _ in picked] == [int(times[1]), int(times[4])]
        ch, sch = idx.channel("/base/rgb"), idx.schema_of("/base/rgb")
        assert ch is not None and ch.topic == "/base/rgb" and sch is not None and sch.name == "foxglove.CompressedImage"
        assert idx.channel("/nosuch") is None and idx.schema_of("/nosuch") is None
        assert idx.message_counts["/joint_states"] == 6 and idx.verify_chunks() == []
        assert sum(1 for _ in idx.iter_raw()) == sum(idx.message_counts.values())


def test_a_file_cut_short_keeps_what_came_before_the_cut(tmp_path: Path) -> None:
    episode = tmp_path / "small-chunks.mcap"
    with EpisodeRecorder(episode, synth.META, chunk_size=16 * 1024) as rec:
        for i in range(6):
            obs, g = synth.synthetic_step(i)
            rec.add_step(0.1 * i, obs, g, obs.q)
        rec.finish({"success": True, "abstained": False, "reason": ""})
    data = episode.read_bytes()
    with McapIndex(episode) as whole:
        offsets = whole.chunk_offsets
    assert len(offsets) >= 2, "the synthetic episode spans several chunks"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: offsets[-1] + 40])  # inside the last chunk record
    with McapIndex(cut) as idx:
        assert idx.status == "crashed" and any("cut off" in p for p in idx.problems)
        assert 0 < len(idx.log_times("/joint_states")) < 6
        lt = int(idx.log_times("/joint_states")[0])
        assert idx.message("/joint_states", lt) is not None


def test_not_an_mcap(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap at all")
    with pytest.raises(CorruptMcap, match="bad magic"):
        McapIndex(bad)


def test_any_mcap_without_episode_metadata(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="another-tool 1.0")
        sid = w.register_schema("demo.Text", "jsonschema", b"{}")
        cid = w.register_channel("/text", "json", sid)
        for i in range(3):
            w.add_message(cid, log_time=1000 + i, publish_time=1000 + i, data=json.dumps({"i": i}).encode())
        w.finish()
    with McapIndex(path) as idx:
        assert idx.status == "ok" and idx.topics == {"/text": "demo.Text"} and idx.metadata == {}
        assert [json.loads(d)["i"] for _, d in idx.iter_topic("/text")] == [0, 1, 2]
