"""The studio's FastAPI app: health, live status as JSON, the episode catalog, static assets."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from app.server import create_app
from app.status import LiveStatus
from obeyed_core.record import EpisodeRecorder
from obeyed_core.types import CameraFrame, Observation


@dataclass
class FakeStudio:
    episodes_dir: Path
    status: LiveStatus = field(default_factory=lambda: LiveStatus(instruction="put the spam tin into the bin",
                                                                    vlm="sim oracle"))

    def status_json(self) -> dict[str, Any]:
        return self.status.to_json() | {"np": np.float32(1.5), "nan": float("nan")}


def _episode(path: Path, steps: int) -> None:
    frame = CameraFrame(rgb=np.zeros((24, 32, 3), np.uint8), K=np.eye(3), T_world_cam=np.eye(4),
                        depth=np.ones((24, 32), np.float32))
    with EpisodeRecorder(path, {"protocol": "distractors", "k": 1, "seed": 5, "policy": "teleop"}) as rec:
        for i in range(steps):
            rec.add_step(0.1 * i, Observation(frame, frame, q=np.zeros(7)), None, np.zeros(7))
        rec.finish({"success": False, "reason": "test"})


def test_health_status_and_catalog(tmp_path: Path) -> None:
    _episode(tmp_path / "a.mcap", 3)
    client = TestClient(create_app(FakeStudio(tmp_path)))
    assert client.get("/healthz").json() == {"ok": True}
    st = client.get("/api/status").json()
    assert st["instruction"] == "put the spam tin into the bin" and st["vlm"] == "sim oracle"
    assert st["np"] == 1.5 and st["nan"] is None  # numpy and non-finite values become plain JSON
    eps = client.get("/api/episodes").json()
    assert eps["dir"] == str(tmp_path)
    [row] = eps["episodes"]
    assert row["name"] == "a" and row["frames"] == 3 and row["seed"] == 5 and row["outcome"]["reason"] == "test"


def test_missing_episode_folder_is_an_empty_catalog(tmp_path: Path) -> None:
    client = TestClient(create_app(FakeStudio(tmp_path / "nope")))
    assert client.get("/api/episodes").json()["episodes"] == []


def test_an_episodes_path_that_is_no_folder_is_a_clear_409_not_a_server_error(tmp_path: Path) -> None:
    not_a_folder = tmp_path / "episodes"
    not_a_folder.write_text("a file where the episodes folder should be")
    r = TestClient(create_app(FakeStudio(not_a_folder)), raise_server_exceptions=False).get("/api/episodes")
    assert r.status_code == 409, r.text
    assert "is not a folder" in r.json()["detail"] and "--episodes" in r.json()["detail"]


def test_static_page_is_served(tmp_path: Path) -> None:
    client = TestClient(create_app(FakeStudio(tmp_path)))
    r = client.get("/static/")
    assert r.status_code == 200 and "/api/status" in r.text
