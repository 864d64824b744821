"""EpisodeReader and the catalog on finished files: decoded frames equal what was recorded, random
access, time series, listing, and `check` catching what Foxglove would choke on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import synthetic_episode as synth
from mcap.writer import Writer

from obeyed_core.record import EpisodeReader, check_episode, list_episodes
from obeyed_core.record import foxglove as fg
from obeyed_core.record.writer import STEP_TOPICS

N = 8


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synth.write_episode(tmp_path_factory.mktemp("read") / "ep.mcap", n=N, grounded_every=2)


def test_meta_outcome_topics_counts(episode: Path) -> None:
    with EpisodeReader(episode) as ep:
        assert ep.status == "ok" and ep.problems == []
        assert len(ep) == N
        assert {k: ep.meta[k] for k in synth.META} == synth.META
        assert ep.outcome == {"steps": N, "success": True, "abstained": False, "reason": ""}
        assert ep.topics == synth.EXPECTED_SCHEMAS
        assert ep.counts["/base/rgb"] == ep.counts["/wrist/depth"] == ep.counts["/joint_states"] == N
        assert ep.counts["/grounding"] == ep.counts["/wrist/proposals"] == N // 2
        assert np.allclose(ep.stamps, 0.1 * np.arange(N), atol=1e-9)
        assert ep.duration_s == pytest.approx(0.1 * (N - 1))


def test_frame_decodes_what_was_recorded(episode: Path) -> None:
    with EpisodeReader(episode) as ep:
        for i in (0, 5, -1):
            fr = ep.frame(i)
            k = i % N
            obs, g = synth.synthetic_step(k)
            assert fr.index == k and fr.stamp == pytest.approx(0.1 * k)
            for view in ("base", "wrist"):
                rv, cam = fr.view(view), obs.frame(view)
                assert rv.rgb is not None and rv.rgb.shape == cam.rgb.shape
                assert np.abs(rv.rgb.astype(int) - cam.rgb).mean() < 4
                assert rv.depth is not None and rv.depth.dtype == np.float32
                valid = np.isfinite(cam.depth) & (cam.depth > 0)
                assert np.abs(rv.depth[valid] - cam.depth[valid]).max() <= 0.0005 + 1e-6
                assert (rv.depth[~valid] == 0).all()
                assert np.array_equal(rv.seg, cam.seg) and rv.seg_ids == synth.SEG_IDS
                assert np.allclose(rv.K, cam.K) and np.allclose(rv.T_world_cam, cam.T_world_cam, atol=1e-9)
                if k % 2 == 0:
                    gv = g.view(view)
                    assert np.array_equal(rv.grounded, gv.image)
                    assert rv.proposals is not None and np.array_equal(rv.proposals.masks, gv.proposals.masks)
                    assert rv.proposals.classes == gv.proposals.classes
                    assert rv.proposals.labels == gv.proposals.labels
                    assert rv.marks is not None and len(rv.marks["texts"]) == 3
                else:
                    assert rv.grounded is None and rv.proposals is None and rv.marks is None
            assert np.allclose(fr.q, obs.q) and fr.joint_names == list(fg.JOINT_NAMES)
            assert np.allclose(fr.action, np.r_[obs.q[:6] + 0.01, 1.0])
            assert fr.instruction == "put the coke can in the bin"
            assert np.allclose(fr.transforms["tcp"], synth.pose(k, 0.2), atol=1e-9)
            if k % 2 == 0:
                assert fr.grounding is not None
                assert fr.grounding.names == ["coke can", "bin"]
                assert fr.grounding.selection("wrist").marks == {"coke can": [1], "bin": [2]}
                assert fr.grounding.timings_ms == {"segment": 2.5, "vlm": 10.0}
                assert fr.grounding.vlm_label == "sim oracle"
            else:
                assert fr.grounding is None


def test_frame_include_decodes_only_what_is_asked(episode: Path) -> None:
    with EpisodeReader(episode) as ep:
        fr = ep.frame(2, include=["rgb", "joint_states"])
        assert fr.base.rgb is not None and fr.q is not None
        assert fr.base.depth is None and fr.base.proposals is None and fr.grounding is None
        with pytest.raises(ValueError, match="unknown"):
            ep.frame(0, include=["colour"])
        with pytest.raises(IndexError):
            ep.frame(N)


def test_frame_back_to_an_observation(episode: Path) -> None:
    with EpisodeReader(episode) as ep:
        obs = ep.frame(3).observation()
    ref, _ = synth.synthetic_step(3)
    assert obs.instruction == ref.instruction and np.allclose(obs.q, ref.q)
    assert np.array_equal(obs.wrist.seg, ref.wrist.seg) and np.allclose(obs.base.K, ref.base.K)


def test_iter_frames_and_series(episode: Path) -> None:
    with EpisodeReader(episode) as ep:
        qs = np.array([fr.q for fr in ep.iter_frames(include=["joint_states"])])
        t, q = ep.joint_series()
        td, qd = ep.joint_series(decode=True)  # the slow path, from the messages themselves
        ta, a = ep.action_series()
        tad, ad = ep.action_series(decode=True)
    assert q.shape == (N, 7) and np.allclose(q, qs) and np.allclose(qd, q) and np.allclose(td, t)
    assert a.shape == (N, 7) and np.allclose(a, ad) and np.allclose(ta, tad)
    assert np.allclose(t, 0.1 * np.arange(N))


def test_list_episodes_reads_summaries(tmp_path: Path, episode: Path) -> None:
    (tmp_path / "a.mcap").write_bytes(episode.read_bytes())
    (tmp_path / "junk.mcap").write_bytes(b"\x00" * 100)
    (tmp_path / "notes.txt").write_text("not an episode")
    rows = list_episodes(tmp_path)
    assert [(r.name, r.status) for r in rows] == [("a", "ok"), ("junk", "corrupt")]
    a = rows[0]
    assert (a.scenario, a.protocol, a.k, a.seed, a.policy, a.frames) == ("distractors", "distractors", 4, 3,
                                                                        "expert", N)
    assert a.duration_s == pytest.approx(0.1 * (N - 1)) and a.outcome is not None and a.outcome["success"]
    assert a.size_mb == pytest.approx(episode.stat().st_size / 1e6)
    with pytest.raises(NotADirectoryError):
        list_episodes(tmp_path / "missing")


def test_check_passes_a_good_file(episode: Path) -> None:
    rep = check_episode(episode)
    assert rep.ok, rep.problems
    assert rep.status == "ok" and rep.frames == N and rep.schemas == synth.EXPECTED_SCHEMAS
    assert rep.counts["/base/seg"] == N and rep.recovered_path is None
    assert "/base/rgb" in rep.text()


def _rewrite(src: Path, dst: Path, *, rename: dict[str, str] | None = None, skip: tuple[str, int] | None = None,
             mangle: str | None = None) -> Path:
    """Copy an episode with one defect: a renamed schema, a dropped message, or a misspelt field."""
    with EpisodeReader(src) as ep, open(dst, "wb") as f:
        w = Writer(f)
        w.start()
        for name, md in ep.metadata.items():
            w.add_metadata(name, md)
        sids = {sid: w.register_schema((rename or {}).get(s.name, s.name), s.encoding, s.data)
                for sid, s in ep.schemas.items()}
        cids = {c.topic: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id])
                for c in ep.channels.values()}
        seen: dict[str, int] = {}
        for topic, lt, pub, seq, data in ep.iter_raw():
            seen[topic] = seen.get(topic, -1) + 1
            if skip == (topic, seen[topic]):
                continue
            if topic == mangle:
                msg = json.loads(data)
                msg["fromat"] = msg.pop("format")
                data = json.dumps(msg).encode()
            w.add_message(cids[topic], lt, data, pub, seq)
        w.finish()
    return dst


def test_check_catches_a_wrong_schema_name(tmp_path: Path, episode: Path) -> None:
    bad = _rewrite(episode, tmp_path / "bad.mcap", rename={"foxglove.RawImage": "RawImage"})
    rep = check_episode(bad)
    assert not rep.ok
    assert any("/base/depth: schema 'RawImage', expected 'foxglove.RawImage'" in p for p in rep.problems)


def test_check_catches_disagreeing_frame_counts(tmp_path: Path, episode: Path) -> None:
    bad = _rewrite(episode, tmp_path / "bad.mcap", skip=("/wrist/rgb", 3))
    rep = check_episode(bad)
    assert not rep.ok and any(p.startswith("/wrist/rgb: 7 frames, expected 8") for p in rep.problems)
    bad2 = _rewrite(episode, tmp_path / "bad2.mcap", skip=("/base/marks", 1))
    assert any("grounding channels disagree" in p for p in check_episode(bad2).problems)


def test_check_catches_a_misspelt_field(tmp_path: Path, episode: Path) -> None:
    bad = _rewrite(episode, tmp_path / "bad.mcap", mangle="/base/rgb")
    rep = check_episode(bad)
    assert any("/base/rgb" in p and "'fromat' is not in the schema" in p for p in rep.problems)


def test_step_topics_cover_every_per_step_channel() -> None:
    assert set(STEP_TOPICS) == set(synth.EXPECTED_SCHEMAS) - {"/segmentation_info"}
