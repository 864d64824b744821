"""Segmenter suggestions on the annotation API: saved as unreviewed revisions, never over an operator's save
(409, as a stale save is), a bad segmenter or an unreadable frame a 400 with the reason."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from obeyed_core.masks import rle_decode, rle_uncompressed
from obeyed_core.record import EpisodeRecorder
from obeyed_core.types import CameraFrame, Observation, SegInfo

H, W = 60, 80
K = np.array([[80.0, 0, W / 2], [0, 80.0, H / 2], [0, 0, 1]])
#: A camera 1 m above the table looking straight down (camera z = world -z, camera x = world x), 3 m from
#: the robot's base: the recorded joint angles put the arm nowhere near the box.
T_DOWN = np.array([[1.0, 0, 0, 3.0], [0, -1, 0, 3.0], [0, 0, -1, 1.0], [0, 0, 0, 1]])
BOX = (slice(20, 40), slice(30, 55))  # rows, cols of a 10 cm box seen from above


@pytest.fixture
def client(tmp_path: Path, annotation_client: Callable[..., TestClient]) -> TestClient:
    eps = tmp_path / "episodes"
    seg = np.zeros((H, W), np.int32)
    seg[BOX] = 30
    ids = {0: SegInfo("background", "background"), 1: SegInfo("table", "table"), 30: SegInfo("mug", "object")}
    depth = np.ones((H, W), np.float32)
    depth[BOX] = 0.9
    meta = {"protocol": "distractors", "seed": 1, "segmenter": "tabletop"}
    with EpisodeRecorder(eps / "sim.mcap", meta) as rec:
        for f in range(3):
            cam = CameraFrame(np.full((H, W, 3), 90, np.uint8), K, T_DOWN, depth=depth, seg=seg, seg_ids=ids)
            rec.add_step(0.1 * f, Observation(cam, cam, q=np.zeros(7)))
        rec.finish({"success": True})
    with EpisodeRecorder(eps / "rgb.mcap", {"protocol": "distractors", "seed": 2}) as rec:
        cam = CameraFrame(np.zeros((H, W, 3), np.uint8), K, T_DOWN)
        rec.add_step(0.0, Observation(cam, cam, q=np.zeros(7)))
        rec.finish({"success": True})
    return annotation_client(eps)


FRAME = "/api/annotate/episodes/sim/frames/1/base"


def _suggest(client: TestClient, segmenter: str, base_revision: int = 0, frame: str = FRAME):  # noqa: ANN202
    return client.post(f"{frame}/suggest", json={"segmenter": segmenter, "base_revision": base_revision})


def test_a_suggestion_is_an_unreviewed_revision_of_the_segmenters_masks(client: TestClient) -> None:
    r = _suggest(client, "tabletop")
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["segmenter"] == "tabletop" and d["revision"] == 1 and not d["reviewed"]
    assert d["record_source"] == "suggested" and len(d["instances"]) == 1
    mask = rle_decode(d["instances"][0]["rle"], height=H, width=W)
    gt = np.zeros((H, W), bool)
    gt[BOX] = True
    assert (mask & gt).sum() / (mask | gt).sum() > 0.8
    again = client.get(FRAME).json()  # stored: the page reads it back
    assert again["revision"] == 1 and again["record_source"] == "suggested"
    assert client.get("/api/annotate/episodes/sim").json()["views"]["base"]["frames"]["1"]["source"] == "suggested"
    r2 = _suggest(client, "sim", base_revision=1)  # a suggestion may replace a suggestion
    assert r2.status_code == 200 and r2.json()["revision"] == 2
    assert [i["name"] for i in r2.json()["instances"]] == ["mug"]


def test_a_save_then_a_suggestion_leaves_the_save(client: TestClient) -> None:
    mine = np.zeros((H, W), bool)
    mine[0:10, 0:10] = True
    body = {"base_revision": 0, "instances": [{"id": 1, "class": "object", "name": "mine",
                                               "rle": rle_uncompressed(mine)}]}
    assert client.put(FRAME, json=body).status_code == 200
    r = _suggest(client, "tabletop", base_revision=1)
    assert r.status_code == 409
    detail = r.json()["detail"]
    assert "operator's saved masks" in detail["message"] and detail["current_revision"] == 1
    kept = client.get(FRAME).json()
    assert kept["revision"] == 1 and kept["record_source"] == "edit"
    assert [i["name"] for i in kept["instances"]] == ["mine"]
    assert client.post(f"{FRAME}/accept", json={"base_revision": 1}).status_code == 200
    assert _suggest(client, "sim", base_revision=2).status_code == 409  # an accepted frame neither
    assert len(client.get(f"{FRAME}/history").json()["revisions"]) == 2


def test_a_stale_base_revision_is_409_and_writes_nothing(client: TestClient) -> None:
    assert _suggest(client, "sim").status_code == 200
    r = _suggest(client, "sim", base_revision=0)
    assert r.status_code == 409 and r.json()["detail"]["current_revision"] == 1
    assert client.get(FRAME).json()["revision"] == 1


@pytest.mark.parametrize(("segmenter", "frame", "reason"), [
    ("watershed", FRAME, "unknown segmenter 'watershed': expected sim, tabletop or yolo:PATH"),
    ("tabletop", "/api/annotate/episodes/rgb/frames/0/base", "needs a metric depth image"),
    ("sim", "/api/annotate/episodes/rgb/frames/0/base", "needs a sim frame with ground-truth seg"),
])
def test_a_bad_segmenter_or_an_unreadable_frame_is_400_with_the_reason(
    client: TestClient, segmenter: str, frame: str, reason: str
) -> None:
    r = _suggest(client, segmenter, frame=frame)
    assert r.status_code == 400 and reason in r.json()["detail"], r.text
    assert client.get(frame).json()["revision"] == 0


def test_the_episode_names_its_segmenter(client: TestClient) -> None:
    assert client.get("/api/annotate/episodes/sim").json()["meta"]["segmenter"] == "tabletop"


def test_weights_outside_the_studio_folder_are_refused_403_and_missing_ones_400(
    client: TestClient, tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    outside = tmp_path_factory.mktemp("elsewhere") / "best.pt"
    outside.write_bytes(b"not loaded: a request may not make the server unpickle any file it names")
    r = _suggest(client, f"yolo:{outside}")
    assert r.status_code == 403 and "weights are loaded only from under" in r.json()["detail"], r.text
    r = _suggest(client, f"yolo:{tmp_path / 'runs' / 'best.pt'}")  # under the studio folder, but missing
    assert r.status_code == 400 and "no such weights file" in r.json()["detail"], r.text
    assert client.get(FRAME).json()["revision"] == 0
