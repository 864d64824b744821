"""The annotation router through FastAPI's TestClient: frames as RLE, saves with base revisions (409 when
stale), accept, propagate, history and the export job."""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from annotation_episodes import FRAME, H, W, masks, record_demo_episodes
from fastapi.testclient import TestClient

from obeyed_core.masks import rle_decode, rle_uncompressed
from obeyed_core.record import EpisodeReader
from obeyed_core.record import foxglove as fg


@pytest.fixture
def client(tmp_path: Path, annotation_client: Callable[..., TestClient]) -> TestClient:
    return annotation_client(record_demo_episodes(tmp_path))


def instance_json(iid: int, cls: str, name: str, mask: np.ndarray) -> dict:
    return {"id": iid, "class": cls, "name": name, "rle": rle_uncompressed(mask)}


def test_page_and_assets(client: TestClient) -> None:
    r = client.get("/annotate")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert '<script type="module" src="/annotate/assets/main.js">' in r.text and "Ctrl+Z" in r.text
    modules = sorted(p.name for p in (Path(__file__).parents[2] / "frontend_assets" / "annotate").glob("*.js"))
    assert "main.js" in modules and "rle.js" in modules
    for name, kind in [(m, "javascript") for m in modules] + [("annotate.css", "text/css")]:
        a = client.get(f"/annotate/assets/{name}")
        assert a.status_code == 200 and kind in a.headers["content-type"], name
        assert "http://" not in a.text and "https://" not in a.text, name  # nothing fetched from outside
    assert client.get("/annotate/assets/..%2Fannotate.py").status_code == 404
    assert client.get("/annotate/assets/missing.js").status_code == 404


def test_catalog_episode_and_image(client: TestClient, tmp_path: Path) -> None:
    eps = client.get("/api/annotate/episodes").json()["episodes"]
    rows = [(e["name"], e["frames"], e["scenario"]) for e in eps]
    assert rows == [("demo", 4, "distractors"), ("sim", 1, "spatial")]
    info = client.get("/api/annotate/episodes/demo").json()
    assert info["frames"] == 4 and set(info["views"]) == {"base", "wrist"}
    assert info["views"]["base"]["width"] == W and info["views"]["base"]["frames"] == {}
    img = client.get(f"{FRAME}/image")
    assert img.status_code == 200 and img.headers["content-type"] == "image/jpeg"
    with EpisodeReader(tmp_path / "episodes" / "demo.mcap") as ep:
        assert img.content == fg.unb64(ep.step_message("/base/rgb", 1)["data"])
    assert client.get("/api/annotate/episodes/nope").status_code == 404
    assert client.get("/api/annotate/episodes/..%2Fepisodes%2Fdemo").status_code == 404
    assert client.get("/api/annotate/episodes/demo/frames/9/base").status_code == 404
    assert client.get("/api/annotate/episodes/demo/frames/0/top").status_code == 422


def test_frame_from_proposals_and_ground_truth(client: TestClient) -> None:
    d = client.get(FRAME).json()
    head = (d["revision"], d["reviewed"], d["source"], d["width"], d["height"])
    assert head == (0, False, "proposals", W, H)
    got = [(i["id"], i["class"], i["name"]) for i in d["instances"]]
    assert got == [(1, "object", "apple"), (2, "robot_arm", "robot_arm")]
    for inst, m in zip(d["instances"], masks(1), strict=True):
        assert isinstance(inst["rle"]["counts"], list) and np.array_equal(rle_decode(inst["rle"]), m)
    sim = client.get("/api/annotate/episodes/sim/frames/0/wrist").json()
    assert sim["source"] == "ground_truth" and sim["recorded_sources"] == ["ground_truth"]
    assert [(i["name"], int(rle_decode(i["rle"]).sum())) for i in sim["instances"]] == [("mug", 400)]


def test_save_then_stale_save_is_409(client: TestClient) -> None:
    edited = masks(1)[0].copy()
    edited[40:50, 0:10] = True
    body = {"base_revision": 0, "instances": [instance_json(1, "object", " green apple ", edited)]}
    r = client.put(FRAME, json=body)
    assert r.status_code == 200, r.text
    d = r.json()
    assert (d["revision"], d["source"], d["reviewed"]) == (1, "correction", False)
    assert d["instances"][0]["name"] == "green apple"
    assert np.array_equal(rle_decode(client.get(FRAME).json()["instances"][0]["rle"]), edited)

    stale = {"base_revision": 0, "instances": [instance_json(1, "robot_arm", "x", masks(1)[1])]}
    r = client.put(FRAME, json=stale)
    assert r.status_code == 409
    detail = r.json()["detail"]
    assert (detail["current_revision"], detail["base_revision"]) == (1, 0)
    assert "revision 1" in detail["message"]
    after = client.get(FRAME).json()
    assert after["revision"] == 1 and after["instances"][0]["name"] == "green apple"  # nothing overwritten

    stale["base_revision"] = 1  # the operator chose "save mine over theirs"
    assert client.put(FRAME, json=stale).json()["revision"] == 2
    revs = client.get(f"{FRAME}/history").json()["revisions"]
    assert [h["revision"] for h in revs] == [1, 2]
    info = client.get("/api/annotate/episodes/demo").json()
    assert info["views"]["base"]["frames"]["1"]["revision"] == 2
    assert client.get(f"{FRAME}?source=proposals").json()["source"] == "proposals"  # start over


def test_bad_saves_are_422(client: TestClient) -> None:
    m = masks(1)[0]
    for inst in (instance_json(1, "table", "", m), {**instance_json(1, "object", "", m), "id": 0},
                 instance_json(1, "object", "", np.zeros((H + 1, W), bool)),
                 {**instance_json(1, "object", "", m), "rle": {"size": [H, W], "counts": [3, 4]}}):
        assert client.put(FRAME, json={"base_revision": 0, "instances": [inst]}).status_code == 422
    two = [instance_json(1, "object", "", m), instance_json(1, "object", "", m)]
    assert client.put(FRAME, json={"base_revision": 0, "instances": two}).status_code == 422
    assert client.get(FRAME).json()["revision"] == 0


def test_accept_and_propagate(client: TestClient) -> None:
    r = client.post(f"{FRAME}/propagate", json={"n": 2})
    assert r.status_code == 400 and "save or accept" in r.json()["detail"]
    d = client.post(f"{FRAME}/accept", json={"base_revision": 0}).json()  # accept the recording as it is
    assert (d["revision"], d["reviewed"], d["source"]) == (1, True, "correction")
    assert len(d["instances"]) == 2
    assert all(np.array_equal(rle_decode(i["rle"]), masks(1)[i["id"] - 1]) for i in d["instances"])
    assert client.post(f"{FRAME}/accept", json={"base_revision": 0}).status_code == 409
    r = client.post(f"{FRAME}/propagate", json={"n": 5})
    assert r.status_code == 200, r.text
    p = r.json()
    assert p["frames"] == [2, 3] and "end of the episode" in p["reason"]
    frames = client.get("/api/annotate/episodes/demo").json()["views"]["base"]["frames"]
    assert {k: (v["reviewed"], v["source"]) for k, v in frames.items()} == {
        "1": (True, "accept"), "2": (False, "propagated"), "3": (False, "propagated")}
    # accepting with the operator's edits saves them and marks the frame reviewed in one revision
    d2 = client.get("/api/annotate/episodes/demo/frames/2/base").json()
    body = {"base_revision": d2["revision"], "instances": [instance_json(4, "object", "pear", masks(2)[0])]}
    d3 = client.post("/api/annotate/episodes/demo/frames/2/base/accept", json=body).json()
    assert (d3["revision"], d3["reviewed"], [i["id"] for i in d3["instances"]]) == (2, True, [4])


def test_export_job(client: TestClient, tmp_path: Path) -> None:
    edited = masks(0)[0] | masks(0)[1]
    client.put("/api/annotate/episodes/demo/frames/0/wrist",
               json={"base_revision": 0, "instances": [instance_json(1, "object", "blob", edited)]})
    r = client.post("/api/annotate/export", json={"format": "coco", "val_fraction": 0, "name": "run1"})
    assert r.status_code == 202
    job = r.json()
    assert job["out"] == str(tmp_path / "exports" / "run1") and job["phase"] == "starting"  # the path up front
    deadline = time.monotonic() + 60
    seen = []
    while job["state"] == "running" and time.monotonic() < deadline:
        time.sleep(0.1)
        job = client.get(f"/api/annotate/export/{job['job']}").json()
        seen.append((job["phase"], job["eta_s"]))
    assert job["state"] == "done" and job["phase"] == "done" and job["eta_s"] == 0.0, job
    assert job["pid"] not in (None, os.getpid())  # its own process: the studio's control loop keeps its GIL
    assert job["elapsed_s"] > 0 and all(ph in ("starting", "reading frames", "writing files") for ph, _ in seen[:-1])
    assert job["done"] == job["total"] == (4 + 1) * 2
    out = tmp_path / "exports" / "run1"
    assert Path(job["out"]) == out and job["report"]["corrected_images"] == 1
    coco = json.loads((out / "annotations" / "instances_train.json").read_text())
    img = next(i for i in coco["images"] if i["file_name"] == "demo__wrist__000000.jpg")
    (ann,) = [a for a in coco["annotations"] if a["image_id"] == img["id"]]
    assert np.array_equal(rle_decode(ann["segmentation"]), edited)
    again = client.post("/api/annotate/export", json={"format": "coco", "name": "run1"}).json()
    while again["state"] == "running":
        time.sleep(0.1)
        again = client.get(f"/api/annotate/export/{again['job']}").json()
    assert again["state"] == "failed" and "overwrite" in again["error"]
    assert client.post("/api/annotate/export", json={"name": "../escape"}).status_code == 422
    assert client.get("/api/annotate/export/nope").status_code == 404


def test_every_concurrent_save_is_answered_with_its_own_revision(client: TestClient,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """8 tabs x 5 saves on one frame: each answer carries the revision and masks that save wrote, and a
    save made from a revision someone else has replaced is refused with 409."""
    from obeyed_core.annotate.store import AnnotationStore

    real_save = AnnotationStore.save

    def slow_after_commit(self, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        rec = real_save(self, *a, **k)
        time.sleep(0.25)  # the lock is released: a busy server lets other saves commit here
        return rec

    monkeypatch.setattr(AnnotationStore, "save", slow_after_commit)
    answers: list[tuple[int, np.ndarray, dict]] = []
    conflicts: list[dict] = []
    lock = threading.Lock()
    barrier = threading.Barrier(8)

    def tab(k: int) -> None:
        base = 0
        barrier.wait()
        for n in range(5):
            mine = np.zeros((H, W), bool)
            mine[k * 7 : k * 7 + 5, n * 15 : n * 15 + 3 + k] = True  # unique to this tab and attempt
            r = client.put(FRAME, json={"base_revision": base, "instances": [instance_json(1, "object",
                                                                                           f"t{k}n{n}", mine)]})
            with lock:
                if r.status_code == 409:
                    conflicts.append(r.json()["detail"])
                    base = r.json()["detail"]["current_revision"]
                    continue
                assert r.status_code == 200, r.text
                answers.append((k * 10 + n, mine, r.json()))
            base = r.json()["revision"]

    threads = [threading.Thread(target=tab, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(answers) + len(conflicts) == 40 and answers
    revisions = [d["revision"] for _, _, d in answers]
    assert sorted(revisions) == list(range(1, len(answers) + 1))  # one answer per revision
    for tag, mine, d in answers:
        (inst,) = d["instances"]
        assert inst["name"] == f"t{tag // 10}n{tag % 10}", (tag, d["revision"])
        assert np.array_equal(rle_decode(inst["rle"]), mine)
        stored = client.get(f"{FRAME}/history").json()["revisions"][d["revision"] - 1]
        assert stored["revision"] == d["revision"]
    for c in conflicts:
        assert c["base_revision"] < c["current_revision"]


@pytest.mark.parametrize("counts", ["", "0", [H * W + 10, -10], [2**32, 0], [2**64], [0.5, H * W - 0.5]])
def test_a_bad_rle_is_422_with_the_reason_and_nothing_is_stored(client: TestClient, tmp_path: Path,
                                                               counts: object) -> None:
    body = {"base_revision": 0, "instances": [{"id": 1, "class": "object", "rle": {"size": [H, W],
                                                                                   "counts": counts}}]}
    r = client.put(FRAME, json=body)
    assert r.status_code == 422, r.text
    err = r.json()["detail"][0]  # a float count fails both forms of the union: two errors
    assert err["loc"][:3] == ["body", "instances", 0] and ("RLE" in err["msg"] or err["loc"][3] == "rle")
    assert client.get(FRAME).json()["revision"] == 0
    assert not (tmp_path / "episodes" / "demo.annotations" / "base").exists()


def test_too_many_instances_or_too_big_a_body_is_refused(client: TestClient) -> None:
    from app.annotate_models import MAX_BODY_BYTES, MAX_INSTANCES

    one = instance_json(1, "object", "", masks(1)[0])
    many = [{**one, "id": k + 1} for k in range(MAX_INSTANCES + 1)]
    r = client.put(FRAME, json={"base_revision": 0, "instances": many})
    assert r.status_code == 422 and str(MAX_INSTANCES) in r.text
    big = b'{"base_revision": 0, "instances": [], "pad": "' + b"x" * MAX_BODY_BYTES + b'"}'
    r = client.put(FRAME, content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "bytes" in r.json()["detail"]
    assert client.get(FRAME).json()["revision"] == 0


@pytest.mark.parametrize("raw", ['{"val_fraction": NaN}', '{"val_fraction": Infinity}', '{"every_n": -Infinity}'])
def test_non_finite_numbers_in_a_body_get_a_plain_json_422(tmp_path: Path, raw: str) -> None:
    from app.server import create_app

    class Studio:
        episodes_dir = tmp_path / "episodes"

        def status_json(self) -> dict:
            return {}

    client = TestClient(create_app(Studio()), raise_server_exceptions=False)
    r = client.post("/api/annotate/export", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    (err,) = r.json()["detail"]  # strict JSON: json.loads above would accept NaN, so check the text too
    assert err["loc"][-1] in ("val_fraction", "every_n") and "NaN" not in r.text.replace('"NaN"', "")
    assert err["input"] in ("NaN", "Infinity", "-Infinity")


def test_export_eta_comes_from_the_rate_since_the_first_report() -> None:
    from app.annotate_export import ExportJob as _Job

    job = _Job(id="j", out=Path("x"))
    assert job.json()["eta_s"] is None and job.json()["phase"] == "starting"
    job.progress(100, 1100, now=10.0)
    assert job.eta_s(10.0) is None  # one report: no rate yet
    job.progress(300, 1100, now=12.0)  # 100 frame-views a second
    assert job.phase == "reading frames" and job.eta_s(12.0) == 8.0
    job.progress(1100, 1100, now=20.0)
    assert job.phase == "writing files" and job.eta_s(20.0) == 0.0
