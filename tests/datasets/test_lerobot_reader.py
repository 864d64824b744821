"""The LeRobot reader on v2.1 and v3.0 folders written like lerobot writes them (see conftest.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import CAMERAS, EPISODES, FPS, frame_code, state_row

from obeyed_core.datasets import DatasetError, LeRobotFolder
from obeyed_core.datasets.mapping import guess_dims, guess_views, sidecar_path


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_every_episode_frame_and_column(make_dataset, version: str) -> None:
    root = make_dataset(version)
    ds = LeRobotFolder(root)
    assert ds.version == version
    assert [(e.index, e.length, e.task) for e in ds.episodes] == [(i, n, t) for i, (n, t) in enumerate(EPISODES)]
    assert ds.cameras == list(CAMERAS)
    assert ds.mapping.base == "observation.images.front" and ds.mapping.wrist == "observation.images.wrist"
    assert ds.mapping.joints == tuple(range(6)) and ds.mapping.gripper == 6 and ds.mapping.guessed
    for e, (n, task) in enumerate(EPISODES):
        with ds.episode(e) as ep:
            assert len(ep) == n and ep.meta["instruction"] == task and ep.meta["policy"] == "dataset"
            assert ep.meta["frames"] == n and ep.meta["source"] == str(root)
            np.testing.assert_allclose(ep.stamps, np.arange(n) / FPS, atol=1e-6)
            t, q = ep.joint_series()
            np.testing.assert_allclose(q, [state_row(e, i) for i in range(n)], atol=1e-6)
            _, a = ep.action_series()
            np.testing.assert_allclose(a, q + 0.5, atol=1e-6)
            for i in range(n):
                fr = ep.frame(i)
                assert frame_code(fr.base.rgb) == (i, e)
                assert frame_code(fr.wrist.rgb) == (i, e)
                assert abs(float(fr.base.rgb[:, -10:].mean()) - 90) < 6
                assert abs(float(fr.wrist.rgb[:, -10:].mean()) - 170) < 6
                assert fr.instruction == task and fr.q is not None and fr.q[6] == float(i >= 3)
            # random access backwards, then forwards again
            assert frame_code(ep.frame(0, include=("rgb",)).base.rgb) == (0, e)
            assert frame_code(ep.frame(n - 1, include=("rgb",)).wrist.rgb) == (n - 1, e)


def test_guesses() -> None:
    assert guess_views(["observation.images.cam_high", "observation.images.cam_left_wrist"]) == (
        "observation.images.cam_high", "observation.images.cam_left_wrist")
    assert guess_views(["observation.images.exterior_image_1_left", "observation.images.hand"]) == (
        "observation.images.exterior_image_1_left", "observation.images.hand")
    assert guess_views(["observation.images.wrist", "observation.images.cam2"]) == (
        "observation.images.cam2", "observation.images.wrist")
    assert guess_views(["observation.image"]) == ("observation.image", None)
    assert guess_dims(7) == ([0, 1, 2, 3, 4, 5], 6)
    assert guess_dims(14) == (list(range(14)), None)


def test_mapping_saved_beside_the_data_never_inside(make_dataset) -> None:
    root = make_dataset("v2.1")
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    ds = LeRobotFolder(root)
    m = ds.mapping.edited(base="observation.images.wrist", wrist="observation.images.front")
    ds.save_mapping(m)
    assert sidecar_path(root) == root.parent / f"{root.name}.obeyed.json"
    assert json.loads(sidecar_path(root).read_text())["mapping"]["base"] == "observation.images.wrist"
    again = LeRobotFolder(root)
    assert again.mapping.base == "observation.images.wrist" and not again.mapping.guessed
    with again.episode(0) as ep:
        assert abs(float(ep.frame(0).base.rgb[:, -10:].mean()) - 170) < 6
    again.sidecar.set_episode(1, flag="bad", note="gripper slips")
    assert LeRobotFolder(root).sidecar.episode(1) == {"flag": "bad", "note": "gripper slips"}
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before


def test_unknown_version_is_one_clear_error(make_dataset) -> None:
    root = make_dataset("v2.1")
    info = json.loads((root / "meta/info.json").read_text())
    info["codebase_version"] = "v1.6"
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"format v1.6 cannot be read here \(v2.1 and v3.0 can\)"):
        LeRobotFolder(root)


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not a LeRobot dataset: info.json is missing"):
        LeRobotFolder(tmp_path)


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_missing_video_file(make_dataset, version: str) -> None:
    root = make_dataset(version)
    victim = next(p for p in (root / "videos").rglob("*.mp4") if "000000" in p.name or "file-000" in p.name)
    victim.unlink()
    ds = LeRobotFolder(root)
    with pytest.raises(DatasetError, match="video file .* is missing"):
        ds.episode(0).close()


def test_mismatched_frame_counts(make_dataset) -> None:
    root = make_dataset("v2.1")
    rows = (root / "meta/episodes.jsonl").read_text().splitlines()
    rows[0] = json.dumps({"episode_index": 0, "tasks": [EPISODES[0][1]], "length": 9})
    (root / "meta/episodes.jsonl").write_text("\n".join(rows) + "\n")
    with pytest.raises(DatasetError, match="6 frames in .* but its metadata says 9"):
        LeRobotFolder(root).episode(0)


def test_video_shorter_than_episode(make_dataset) -> None:
    root = make_dataset("v2.1")
    # episode 1's videos have 4 frames; give it the 6-frame table of episode 0 relabelled as episode 1
    t = pq.read_table(root / "data/chunk-000/episode_000000.parquet")
    t = t.set_column(t.column_names.index("episode_index"), "episode_index", pa.array([1] * 6, pa.int64()))
    pq.write_table(t, root / "data/chunk-000/episode_000001.parquet")
    rows = (root / "meta/episodes.jsonl").read_text().splitlines()
    rows[1] = json.dumps({"episode_index": 1, "tasks": [EPISODES[1][1]], "length": 6})
    (root / "meta/episodes.jsonl").write_text("\n".join(rows) + "\n")
    with pytest.raises(DatasetError, match="has 4 frames but episode 1 needs frames up to 6"):
        LeRobotFolder(root).episode(1)


def test_unknown_camera_key(make_dataset) -> None:
    root = make_dataset("v3.0")
    ds = LeRobotFolder(root)
    with pytest.raises(DatasetError, match=r"camera key 'observation.images.side' \(base view\) is not in the dataset"):
        ds.save_mapping(ds.mapping.edited(base="observation.images.side"))
    assert not sidecar_path(root).exists()
