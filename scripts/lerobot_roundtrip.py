"""Check the dataset reader and the grounded writer against lerobot itself (not run by the test suite).

Three steps, in two virtualenvs (lerobot is not a dependency of this project):

  # 1. lerobot 0.3.3 writes a small v2.1 dataset with LeRobotDataset.create / add_frame / save_episode
  HF_HUB_OFFLINE=1 /tmp/lerobot-venv/bin/python scripts/lerobot_roundtrip.py make WORK
  # 2. this project reads it (every frame), grounds it and writes the grounded copy (v2.1, raw + grounded),
  #    saving the grounded reference frames to WORK/reference.npz
  PYTHONPATH=$PWD .venv/bin/python scripts/lerobot_roundtrip.py ground WORK
  # 3. lerobot loads the copy and checks every frame and column against the source and the reference
  HF_HUB_OFFLINE=1 /tmp/lerobot-venv/bin/python scripts/lerobot_roundtrip.py check WORK

The lerobot venv: `python3 -m venv /tmp/lerobot-venv && /tmp/lerobot-venv/bin/pip install lerobot==0.3.3`.
The same three steps with a last argument `v3.0` and lerobot 0.4.2 (which writes and reads v3.0 only) check
the v3.0 reader and writer: lerobot 0.4.2 writes, the grounded copy is v3.0, lerobot 0.4.2 loads it. A
0.4.2 venv that reuses the 0.3.3 one's packages: `python3 -m venv /tmp/lerobot04`, a .pth file in its
site-packages naming /tmp/lerobot-venv's site-packages, `pip install --no-deps lerobot==0.4.2 accelerate`.
Step 2 grounds with real backends but no trained weights: a random-init YOLO11n-seg (it proposes nothing,
so every frame is rejected and the grounded views are blank), a tiny random Depth Anything and a local
OpenAI-compatible stub server; it checks the data plumbing, not grounding quality.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

H, W, FPS = 96, 128, 10
EPISODES = [(12, "pick up the red cube and place it in the grey bin"), (8, "put the blue box in the grey bin")]
V3 = len(sys.argv) > 3 and sys.argv[3] == "v3.0"
SRC, OUT = ("src_v30", "grounded_v30") if V3 else ("src_v21", "grounded_v21")


def image(cam: int, e: int, i: int) -> np.ndarray:
    img = np.full((H, W, 3), 60 + 80 * cam, np.uint8)
    img[20:60, 10 + 4 * i : 40 + 4 * i] = (200, 40 + 60 * e, 30)
    return img


def make(work: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = [f"j{d}" for d in range(6)] + ["gripper"]
    features = {
        "observation.state": {"dtype": "float32", "shape": (7,), "names": names},
        "action": {"dtype": "float32", "shape": (7,), "names": names},
        "observation.images.exterior": {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channels"]},
        "observation.images.wrist": {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create(repo_id="local/src", root=work / SRC, fps=FPS, features=features, robot_type="test",
                               use_videos=True)
    for e, (n, task) in enumerate(EPISODES):
        for i in range(n):
            q = np.array([0.1 * i + e + 0.01 * d for d in range(6)] + [float(i > n // 2)], np.float32)
            frame = {"observation.state": q, "action": q + 0.5, "observation.images.exterior": image(0, e, i),
                     "observation.images.wrist": image(1, e, i)}
            if V3:  # lerobot 0.4: the task is a key of the frame
                ds.add_frame({**frame, "task": task})
            else:
                ds.add_frame(frame, task=task)
        ds.save_episode()
    if V3:
        ds.finalize()  # lerobot 0.4 closes its open parquet writers here
    print(f"lerobot wrote {work / SRC}: {ds.meta.total_episodes} episodes, {ds.meta.total_frames} frames")


def ground(work: Path) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "datasets"))
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "core"))
    import os
    import socket
    import threading
    import time

    import matplotlib
    import uvicorn
    from fastapi import FastAPI
    from test_depth_anything import _save_tiny_depth_anything

    from obeyed_core.datasets import LeRobotFolder
    from obeyed_core.datasets.ground import ground_dataset, work_dir
    from obeyed_core.pipeline import GrounderConfig
    from obeyed_core.record import EpisodeReader

    src = LeRobotFolder(work / SRC)
    print(f"read {src.root}: {src.version}, cameras {src.cameras}, mapping {src.mapping.describe()}")
    for info in src.episodes:
        with src.episode(info.index) as ep:
            for i in range(len(ep)):
                fr = ep.frame(i)
                for cam, view in ((0, "base"), (1, "wrist")):
                    err = np.abs(fr.view(view).rgb.astype(int) - image(cam, info.index, i).astype(int)).mean()
                    assert err < 6, (info.index, i, view, err)
            print(f"  episode {info.index}: {len(ep)} frames, task {ep.meta['instruction']!r}: every frame matches")

    cfg = work / "yolo_cfg"
    (cfg / "Ultralytics").mkdir(parents=True, exist_ok=True)
    (cfg / "Ultralytics/Arial.ttf").write_bytes((Path(matplotlib.get_data_path()) / "fonts/ttf/DejaVuSans.ttf").read_bytes())
    os.environ.update(YOLO_OFFLINE="1", YOLO_AUTOINSTALL="0", YOLO_CONFIG_DIR=str(cfg))
    from ultralytics import YOLO

    YOLO("yolo11n-seg.yaml").save(str(work / "rand.pt"))
    _save_tiny_depth_anything(work / "da_tiny")
    app = FastAPI()

    @app.post("/v1/chat/completions")
    async def chat() -> dict:
        return {"choices": [{"index": 0, "message": {"role": "assistant", "content": "{}"}}]}

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True).start()
    while not server.started:
        time.sleep(0.01)
    url = f"http://127.0.0.1:{sock.getsockname()[1]}/v1#stub"
    rep = ground_dataset(work / SRC, work / OUT, segmenter=f"yolo:{work / 'rand.pt'}", vlm=f"openai:{url}",
                         depth=f"depth-anything:{work / 'da_tiny'}", config=GrounderConfig(language="rules"),
                         workers=0, fmt="same", views="both", overwrite=True, progress=False)
    print("grounded:", json.dumps(rep.to_json()))
    ref = {}
    for info in src.episodes:
        path = next((work_dir(work / OUT) / "grounded").glob(f"*_ep{info.index:06d}.mcap"))
        with EpisodeReader(path) as g:
            for view in ("base", "wrist"):
                ref[f"{info.index}/{view}"] = np.stack([g.frame(i, include=("grounded",)).view(view).grounded
                                                        for i in range(len(g))])
    np.savez_compressed(work / "reference.npz", **ref)
    server.should_exit = True


def check(work: Path) -> None:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = LeRobotDataset(repo_id="local/src", root=work / SRC)
    out = LeRobotDataset(repo_id="local/grounded", root=work / OUT)
    ref = np.load(work / "reference.npz")
    assert out.meta.total_episodes == src.meta.total_episodes and len(out) == len(src), (len(out), len(src))
    assert out.meta.tasks.equals(src.meta.tasks) if hasattr(out.meta.tasks, "equals") else out.meta.tasks == src.meta.tasks
    keys = {"observation.images.exterior": "base", "observation.images.wrist": "wrist"}
    worst = {"raw": 0.0, "grounded": 0.0}
    for k in range(len(src)):
        a, b = src[k], out[k]
        for col, v in a.items():
            if col in keys:
                raw = (b[col] * 255).round().to(torch.int32)
                worst["raw"] = max(worst["raw"], float((raw - (v * 255).round().to(torch.int32)).abs().float().mean()))
                e, i = int(a["episode_index"]), int(a["frame_index"])
                g = torch.from_numpy(ref[f"{e}/{keys[col]}"][i]).permute(2, 0, 1).to(torch.int32)
                got = (b[f"{col}_grounded"] * 255).round().to(torch.int32)
                worst["grounded"] = max(worst["grounded"], float((got - g).abs().float().mean()))
            elif isinstance(v, torch.Tensor):
                assert torch.equal(v, b[col]), (k, col, v, b[col])
            else:
                assert v == b[col], (k, col, v, b[col])
    assert worst["raw"] < 8 and worst["grounded"] < 8, worst
    print(f"lerobot loaded {work / OUT}: {out.meta.total_episodes} episodes, {len(out)} frames, features "
          f"{sorted(out.meta.features)}; every column equal to the source; mean |pixel error| per frame at most "
          f"{worst['raw']:.2f} (raw streams, re-encoded) and {worst['grounded']:.2f} (grounded vs reference), 0..255")


if __name__ == "__main__":
    step, work = sys.argv[1], Path(sys.argv[2])
    work.mkdir(parents=True, exist_ok=True)
    {"make": make, "ground": ground, "check": check}[step](work)
