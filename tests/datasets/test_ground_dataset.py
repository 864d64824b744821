"""Grounding a LeRobot dataset into a new one: real backends (tabletop segmenter, an OpenAI-compatible VLM
server, a tiny random Depth Anything), the batch machinery, the writer; the input tree hashed before/after."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import uvicorn
from conftest import CAMERAS, FPS, state_row
from fastapi import FastAPI, Request

from obeyed_core.datasets import DatasetError, LeRobotFolder
from obeyed_core.datasets.ground import ground_dataset, work_dir
from obeyed_core.export.seg import export_seg
from obeyed_core.pipeline import GrounderConfig
from obeyed_core.record import EpisodeReader

TASK_A = "pick up the red cube and place it in the grey bin"
TASK_B = "put the red cube in the grey bin"
EPISODES = [(5, TASK_A), (4, TASK_B)]


def tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        h.update(str(p.relative_to(root)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def vlm_url() -> Iterator[str]:
    """An OpenAI-compatible chat server that always names mark 1 for the cube and 2 for the bin."""
    app = FastAPI()

    @app.get("/v1/models")
    async def models() -> dict:
        return {"object": "list", "data": [{"id": "test-vlm", "object": "model"}]}

    @app.post("/v1/chat/completions")
    async def chat(request: Request) -> dict:
        await request.json()
        text = '{"red cube": [1], "grey bin": [2]}'
        return {"id": "x", "object": "chat.completion",
                "choices": [{"index": 0, "message": {"role": "assistant", "content": text}}]}

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    yield f"http://127.0.0.1:{sock.getsockname()[1]}/v1"
    server.should_exit = True
    thread.join(5)
    sock.close()


@pytest.fixture(scope="module")
def tiny_da(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("transformers")
    sys.path.insert(0, str(Path(__file__).parents[1] / "core"))
    from test_depth_anything import _save_tiny_depth_anything

    p = tmp_path_factory.mktemp("da_tiny")
    _save_tiny_depth_anything(p)
    return p


@pytest.fixture(scope="module")
def yolo_pt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A random-init YOLO11n-seg (no download): it proposes nothing, so grounding rejects every frame; these
    tests check the dataset plumbing, not mask quality."""
    pytest.importorskip("ultralytics")
    import matplotlib

    d = tmp_path_factory.mktemp("yolo")
    (d / "Ultralytics").mkdir()
    font = Path(matplotlib.get_data_path()) / "fonts/ttf/DejaVuSans.ttf"
    (d / "Ultralytics/Arial.ttf").write_bytes(font.read_bytes())
    for k, v in (("YOLO_OFFLINE", "1"), ("YOLO_AUTOINSTALL", "0"), ("YOLO_CONFIG_DIR", str(d))):
        os.environ.setdefault(k, v)
    from ultralytics import YOLO

    YOLO("yolo11n-seg.yaml").save(str(d / "rand.pt"))
    return d / "rand.pt"


def _ground(root: Path, out: Path, vlm_url: str, tiny_da: Path, yolo_pt: Path, **kw) -> dict:
    return ground_dataset(root, out, segmenter=f"yolo:{yolo_pt}", vlm=f"openai:{vlm_url}#test-vlm",
                          depth=f"depth-anything:{tiny_da}", config=GrounderConfig(language="rules"), workers=0,
                          progress=False, video_codec="h264", **kw).to_json()


@pytest.mark.parametrize(("version", "fmt"), [("v2.1", "same"), ("v3.0", "same"), ("v3.0", "v2.1")])
def test_grounded_copy(make_dataset, tmp_path: Path, vlm_url: str, tiny_da: Path, yolo_pt: Path, version: str, fmt: str) -> None:
    root = make_dataset(version, EPISODES)
    before = tree_hash(root)
    out = tmp_path / "grounded_ds"
    rep = _ground(root, out, vlm_url, tiny_da, yolo_pt, fmt=fmt)
    assert tree_hash(root) == before  # the original is untouched
    assert rep["episodes"] == 2 and rep["imported"] == 2 and rep["crossview"] == "vlm"
    want = version if fmt == "same" else fmt
    assert rep["format"] == want and rep["video_keys"] == list(CAMERAS)

    src, dst = LeRobotFolder(root), LeRobotFolder(out)
    assert dst.version == want and dst.tasks == src.tasks
    assert [(e.index, e.length, e.tasks) for e in dst.episodes] == [(e.index, e.length, e.tasks) for e in src.episodes]
    assert dst.cameras == src.cameras
    grounded = work_dir(out) / "grounded"
    for e in src.episodes:
        a, b = src.rows(e), dst.rows(dst.episode_info(e.index))
        assert a.column_names == b.column_names
        for col in a.column_names:
            assert a[col].to_pylist() == b[col].to_pylist(), col
        with dst.episode(e.index) as ep, EpisodeReader(next(grounded.glob(f"*_ep{e.index:06d}.mcap"))) as g:
            assert len(g) == e.length
            for i in range(e.length):
                got, ref = ep.frame(i, include=("rgb",)), g.frame(i, include=("grounded",))
                for view in ("base", "wrist"):
                    diff = np.abs(got.view(view).rgb.astype(int) - ref.view(view).grounded.astype(int)).mean()
                    assert diff < 8, (e.index, i, view, diff)
            np.testing.assert_allclose(ep.joint_series()[1], [state_row(e.index, i) for i in range(e.length)],
                                       atol=1e-6)
    if want == "v2.1":
        rows = [json.loads(line) for line in (out / "meta/episodes_stats.jsonl").read_text().splitlines()]
        assert [r["episode_index"] for r in rows] == [0, 1]
        st = rows[1]["stats"]
        assert st["observation.extra"]["min"] == [1.0, 0.0] and st["observation.extra"]["max"] == [1.0, 3.0]
        assert np.asarray(st[CAMERAS[0]]["mean"]).shape == (3, 1, 1) and st["timestamp"]["count"] == [4]
    else:
        st = json.loads((out / "meta/stats.json").read_text())
        assert st["observation.extra"]["min"] == [0.0, 0.0] and st["observation.extra"]["max"] == [1.0, 4.0]
        assert st["index"]["count"] == [9] and np.asarray(st[CAMERAS[1]]["std"]).shape == (3, 1, 1)


def test_resume_both_views_and_refusals(make_dataset, tmp_path: Path, vlm_url: str, tiny_da: Path, yolo_pt: Path) -> None:
    root = make_dataset("v2.1", EPISODES)
    out = tmp_path / "g"
    _ground(root, out, vlm_url, tiny_da, yolo_pt)
    with pytest.raises(DatasetError, match="exists and is not empty; pass --overwrite"):
        _ground(root, out, vlm_url, tiny_da, yolo_pt)
    rep = _ground(root, out, vlm_url, tiny_da, yolo_pt, overwrite=True, views="both")
    assert rep["imported"] == 0 and rep["import_skipped"] == 2 and rep["grounding"]["skipped"] == 2
    assert rep["video_keys"] == [CAMERAS[0], f"{CAMERAS[0]}_grounded", CAMERAS[1], f"{CAMERAS[1]}_grounded"]
    dst = LeRobotFolder(out)
    assert dst.cameras == rep["video_keys"] and dst.fps == FPS
    # the grounded episodes are ordinary recordings: `export seg` (and the mask page) take them as they are
    seg = export_seg(work_dir(out) / "grounded", tmp_path / "seg", progress=False)
    assert sum(s["images"] for s in seg.to_json()["splits"].values()) == 2 * sum(n for n, _ in EPISODES)
    with pytest.raises(DatasetError, match="must lie outside the input"):
        _ground(root, root / "inside", vlm_url, tiny_da, yolo_pt)
    with pytest.raises(DatasetError, match="geometric cross-view needs intrinsics and extrinsics"):
        _ground(root, tmp_path / "g2", vlm_url, tiny_da, yolo_pt, crossview="geometric")
    assert not (tmp_path / "g2").exists() and not (tmp_path / "g2.tmp").exists()


def test_foxglove_mcap_grounds(tmp_path: Path, vlm_url: str, tiny_da: Path, yolo_pt: Path) -> None:
    from test_mcap_source import N, write_foxglove

    rec = write_foxglove(tmp_path / "rec.mcap")
    before = hashlib.sha256(rec.read_bytes()).hexdigest()
    with pytest.raises(DatasetError, match="no task / instruction recorded; give one with --instruction"):
        _ground(rec, tmp_path / "out", vlm_url, tiny_da, yolo_pt)
    rep = _ground(rec, tmp_path / "out", vlm_url, tiny_da, yolo_pt, instruction=TASK_A)
    assert rep["format"] == "mcap episodes" and rep["episodes"] == 1 and rep["frames"] == N
    (path,) = (work_dir(tmp_path / "out") / "grounded").glob("*.mcap")
    with EpisodeReader(path) as g:
        assert len(g) == N
        fr = g.frame(N - 1, include=("grounded", "rgb", "calibration"))
        assert fr.base.grounded is not None and fr.wrist.grounded is not None
        assert fr.base.K[0, 0] == 50.0  # the recording's own calibration
    assert hashlib.sha256(rec.read_bytes()).hexdigest() == before  # the recording is untouched
