"""The grounded-dataset writer driven directly: a recorded grounded episode per dataset episode, no
grounding backends (those are covered by test_ground_dataset.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from conftest import CAMERAS, FPS, H, W, frame_image
from synthetic_episode import H as GH
from synthetic_episode import W as GW
from synthetic_episode import write_episode

from obeyed_core.datasets import LeRobotFolder
from obeyed_core.datasets.catalog import LeRobotDataset
from obeyed_core.datasets.video import VideoFile
from obeyed_core.datasets.writer import write_grounded_dataset
from obeyed_core.record import EpisodeReader


def test_v21_episode_in_chunk_one(make_dataset, tmp_path: Path) -> None:  # noqa: ANN001
    """Episode 1000 lies in chunk-001: every stream's video is written and read back there."""
    n = 3
    ds = LeRobotDataset(make_dataset("v2.1", [(n, "pick up the red cube")], first=1000))
    assert [e.index for e in ds.folder.episodes] == [1000]
    grounded = write_episode(tmp_path / "g.mcap", n=n)
    out = tmp_path / "out"
    rep = write_grounded_dataset(ds, {1000: grounded}, out, fmt="v2.1", views="both", video_codec="h264",
                                 progress=False)
    keys = [CAMERAS[0], f"{CAMERAS[0]}_grounded", CAMERAS[1], f"{CAMERAS[1]}_grounded"]
    assert rep["episodes"] == 1 and rep["frames"] == n and rep["video_keys"] == keys
    info = json.loads((out / "meta/info.json").read_text())
    assert info["total_chunks"] == 2  # chunk-000 .. chunk-001, as lerobot counts them
    for key in keys:
        assert (out / f"videos/chunk-001/{key}/episode_001000.mp4").is_file()
        size = (H, W) if key in CAMERAS else (GH, GW)
        assert (info["features"][key]["info"]["video.height"], info["features"][key]["info"]["video.width"]) == size
    assert (out / "data/chunk-001/episode_001000.parquet").is_file()
    dst = LeRobotFolder(out)
    assert [e.index for e in dst.episodes] == [1000] and dst.cameras == keys
    (info_ep,) = dst.episodes
    t = (n - 1) / FPS
    with EpisodeReader(grounded) as g:
        want = {CAMERAS[0]: frame_image(CAMERAS[0], 1000, n - 1),
                f"{CAMERAS[1]}_grounded": g.frame(n - 1, include=("grounded",)).wrist.grounded}
    for key, ref in want.items():
        video = VideoFile(out / info_ep.videos[key][0], FPS)
        try:
            assert np.abs(video.frame_at(t).astype(int) - ref.astype(int)).mean() < 8, key
        finally:
            video.close()
