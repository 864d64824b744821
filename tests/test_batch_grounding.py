"""Batch grounding of recorded episodes: local processes (spawned), resumability, and Ray when installed."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from obeyed_core import batch
from obeyed_core.batch import ground_episodes
from obeyed_core.record import EpisodeReader, EpisodeRecorder, check_episode
from obeyed_core.types import CameraFrame, Observation, SegInfo

H, W = 64, 96
TASK = "put the red can in the grey bin"
STEPS = 6


def _frame(i: int, view: str) -> CameraFrame:
    """Robot arm (id 1), the red can (id 2) moving right, the grey bin (id 3), a distractor (id 4)."""
    rgb = np.full((H, W, 3), 50, np.uint8)
    seg = np.zeros((H, W), np.int32)
    depth = np.full((H, W), 1.3, np.float32)
    x = (10 if view == "base" else 4) + 3 * i
    seg[20:40, x:x + 14], rgb[20:40, x:x + 14], depth[20:40, x:x + 14] = 2, (200, 30, 30), 1.0
    seg[35:60, 60:90], rgb[35:60, 60:90], depth[35:60, 60:90] = 3, (128, 128, 128), 1.1
    seg[2:14, 70:90], rgb[2:14, 70:90], depth[2:14, 70:90] = 4, (30, 160, 30), 1.05
    seg[0:12, 0:30], rgb[0:12, 0:30], depth[0:12, 0:30] = 1, (230, 230, 230), 0.6
    ids = {1: SegInfo("ur10e", "robot_arm"), 2: SegInfo("red can", "object"), 3: SegInfo("grey bin", "bin"),
           4: SegInfo("green bottle", "object")}
    K = np.array([[80.0, 0, W / 2], [0, 80.0, H / 2], [0, 0, 1]])
    return CameraFrame(rgb=rgb, K=K, T_world_cam=np.eye(4), depth=depth, seg=seg, seg_ids=ids, stamp=i * 0.1)


def record_raw(path: Path, seed: int, *, ground_truth: bool = True) -> None:
    """A demo as the sim records it before grounding: cameras, depth, ground truth, q, actions; no grounding."""
    with EpisodeRecorder(path, {"scenario": "synthetic", "seed": seed, "instruction": TASK}) as rec:
        for i in range(STEPS):
            q = np.r_[np.full(6, 0.1 * seed) + 0.01 * i, float(i > 2)]
            base, wrist = _frame(i, "base"), _frame(i, "wrist")
            if not ground_truth:  # a real camera: no segmentation to ground with the sim segmenter
                base.seg = base.seg_ids = wrist.seg = wrist.seg_ids = None
            obs = Observation(base, wrist, q=q, instruction=TASK, stamp=i * 0.1)
            rec.add_step(i * 0.1, obs, None, q + 0.02, T_world_tcp=np.eye(4))
        rec.finish({"success": True, "abstained": False, "reason": "", "seed": seed})


@pytest.fixture
def episodes(tmp_path: Path) -> Path:
    d = tmp_path / "episodes"
    for seed in range(2):
        record_raw(d / f"ep{seed}.mcap", seed)
    return d


def _check_grounded(source: Path, output: Path) -> None:
    assert check_episode(output).ok
    with EpisodeReader(source) as src, EpisodeReader(output) as out:
        assert len(out) == len(src) == STEPS
        assert out.meta["grounded_from"] == source.name and out.meta["grounding"]["vlm_label"] == "sim oracle"
        assert out.outcome is not None and out.outcome["seed"] == src.outcome["seed"]
        assert out.outcome["grounding"]["frames"] == STEPS and not out.outcome["grounding"]["rejected"]
        np.testing.assert_allclose(out.stamps, src.stamps)
        for i in range(STEPS):
            a, b = src.frame(i), out.frame(i)
            np.testing.assert_array_equal(a.q, b.q)
            np.testing.assert_array_equal(a.action, b.action)
            assert b.instruction == TASK and np.array_equal(b.transforms["tcp"], np.eye(4))
            assert b.grounding is not None and b.grounding.names == ["red can", "grey bin"]
            for view in ("base", "wrist"):
                va, vb = a.view(view), b.view(view)
                np.testing.assert_array_equal(va.depth, vb.depth)
                np.testing.assert_array_equal(va.seg, vb.seg)
                assert np.abs(va.rgb.astype(int) - vb.rgb.astype(int)).mean() < 2.0  # JPEG re-encoded
                assert vb.grounded is not None and vb.grounded.shape == (H, W, 3)
                visible = vb.grounded.any(axis=2)
                keep = np.isin(va.seg, [1, 2, 3])  # arm, can, bin: the distractor and table are blacked out
                assert visible[va.seg == 2].mean() > 0.9 and visible[va.seg == 3].mean() > 0.9
                assert not visible[~keep].any()


def test_two_local_workers_ground_every_episode_and_resume(episodes: Path, tmp_path: Path) -> None:
    out = tmp_path / "grounded"
    report = ground_episodes(episodes, out, workers=2, progress=False)
    assert (report.backend, report.workers) == ("processes", 2)
    assert report.episodes == 2 and report.frames == 2 * STEPS and not report.failed and not report.skipped
    assert report.frames_per_s == pytest.approx(report.frames / report.seconds)
    assert sorted(p.name for p in out.iterdir()) == ["ep0.mcap", "ep1.mcap"]
    for name in ("ep0.mcap", "ep1.mcap"):
        _check_grounded(episodes / name, out / name)

    again = ground_episodes(episodes, out, workers=2, progress=False)
    assert again.episodes == 0 and again.frames == 0
    assert sorted(p.name for p in again.skipped) == ["ep0.mcap", "ep1.mcap"]

    # a run killed mid-episode leaves a ".part": it is removed and that episode alone is redone
    kept = (out / "ep0.mcap").stat().st_mtime_ns
    (out / "ep1.mcap").unlink()
    (out / "ep1.mcap.part").write_bytes(b"\x89MCAP0\r\n truncated")
    resumed = ground_episodes(episodes, out, workers=2, progress=False)
    assert [r.source.name for r in resumed.results] == ["ep1.mcap"] and [p.name for p in resumed.skipped] == ["ep0.mcap"]
    assert (out / "ep0.mcap").stat().st_mtime_ns == kept
    assert sorted(p.name for p in out.iterdir()) == ["ep0.mcap", "ep1.mcap"]
    _check_grounded(episodes / "ep1.mcap", out / "ep1.mcap")


def test_inline_matches_processes_and_foreign_outputs_are_left_alone(episodes: Path, tmp_path: Path) -> None:
    procs, inline = tmp_path / "procs", tmp_path / "inline"
    ground_episodes(episodes, procs, workers=2, progress=False)
    foreign = inline / "ep1.mcap"
    foreign.parent.mkdir()
    foreign.write_bytes(b"not ours")
    report = ground_episodes(episodes, inline, workers=0, progress=False)
    assert report.backend == "inline" and [r.source.name for r in report.results] == ["ep0.mcap"]
    assert [p.name for p, _ in report.ignored] == ["ep1.mcap"] and foreign.read_bytes() == b"not ours"
    with EpisodeReader(procs / "ep0.mcap") as a, EpisodeReader(inline / "ep0.mcap") as b:
        for i in range(STEPS):
            for view in ("base", "wrist"):
                np.testing.assert_array_equal(a.frame(i).view(view).grounded, b.frame(i).view(view).grounded)


def test_unfinished_inputs_are_ignored_and_failures_reported(tmp_path: Path) -> None:
    src = tmp_path / "episodes"
    record_raw(src / "ok.mcap", 0)
    rec = EpisodeRecorder(src / "crashed.mcap", {"instruction": TASK})  # never finished: crashed.mcap.part
    rec.add_step(0.0, Observation(_frame(0, "base"), _frame(0, "wrist"), q=np.zeros(7)), None, np.zeros(7))
    report = ground_episodes(src, tmp_path / "out", workers=0, progress=False)
    assert [r.source.name for r in report.results] == ["ok.mcap"]
    assert [p.name for p, _ in report.ignored] == ["crashed.mcap.part"]

    # frames the sim segmenter cannot ground: that episode fails, reported, and nothing half-written stays
    record_raw(src / "camera.mcap", 1, ground_truth=False)
    failed = ground_episodes(src, tmp_path / "out", workers=2, progress=False)
    assert [p.name for p in failed.skipped] == ["ok.mcap"]
    assert [p.name for p, _ in failed.failed] == ["camera.mcap"] and "seg" in failed.failed[0][1]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["ok.mcap"]


def test_arguments_are_checked(episodes: Path) -> None:
    with pytest.raises(ValueError, match="differ"):
        ground_episodes(episodes, episodes, progress=False)
    with pytest.raises(ValueError, match="workers"):
        ground_episodes(episodes, episodes.parent / "o", workers=-1, progress=False)


def test_ray_missing_names_the_extra(episodes: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed, whether it is or not
    with pytest.raises(RuntimeError, match=r"`ray` extra"):
        ground_episodes(episodes, tmp_path / "out", ray_address="local", progress=False)


def test_ray_local_cluster(episodes: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    ref = tmp_path / "procs"
    ground_episodes(episodes, ref, workers=0, progress=False)
    out = tmp_path / "ray"
    report = ground_episodes(episodes, out, workers=2, ray_address="local", progress=False)  # ray.init(num_cpus=2)
    assert report.backend == "ray" and report.episodes == 2 and report.frames == 2 * STEPS and not report.failed
    for name in ("ep0.mcap", "ep1.mcap"):
        _check_grounded(episodes / name, out / name)
        with EpisodeReader(ref / name) as a, EpisodeReader(out / name) as b:
            np.testing.assert_array_equal(a.frame(STEPS - 1).base.grounded, b.frame(STEPS - 1).base.grounded)
    assert ground_episodes(episodes, out, ray_address="local", progress=False).episodes == 0  # resumable too
    assert batch.RAY_EXTRA_HINT.startswith("install the `ray` extra")
