"""`obeyed serve grounding`: real frames in, grounded views out; bad input gets a clear 4xx."""

from __future__ import annotations

import base64
import io
import json

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.grounding_service import create_service
from obeyed_core.sim.scenarios import sample_scenario

pytestmark = pytest.mark.sim


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def _png(rgb: np.ndarray) -> bytes:
    return cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()


@pytest.fixture(scope="module")
def scene(sim_world):  # noqa: ANN001, ANN201
    sc = sample_scenario("distractors", k=4, seed=2)
    sim_world.reset(sc)
    return sc, sim_world.observe(sc.instruction)


def _request(obs, instruction: str, **over):  # noqa: ANN001, ANN202
    files = {"base_rgb": ("b.png", _png(obs.base.rgb)), "wrist_rgb": ("w.npy", _npy(obs.wrist.rgb)),
             "base_depth": ("bd.npy", _npy(obs.base.depth)), "wrist_depth": ("wd.npy", _npy(obs.wrist.depth)),
             "base_seg": ("bs.npy", _npy(obs.base.seg)), "wrist_seg": ("ws.npy", _npy(obs.wrist.seg))}
    data = {"instruction": instruction, "base_K": json.dumps(obs.base.K.tolist()),
            "wrist_K": json.dumps(obs.wrist.K.tolist()),
            "base_T_world_cam": json.dumps(obs.base.T_world_cam.tolist()),
            "wrist_T_world_cam": json.dumps(obs.wrist.T_world_cam.tolist()),
            "seg_ids": json.dumps({str(k): {"name": v.name, "kind": v.kind} for k, v in obs.base.seg_ids.items()}),
            "q": json.dumps(obs.q.tolist())}
    for k, v in over.items():
        (files if k in files else data)[k] = v
    return data, files


def test_service_grounds_and_steps_a_session(scene) -> None:  # noqa: ANN001
    sc, obs = scene
    client = TestClient(create_service(segmenter="sim", vlm="oracle", depth="sensor"))
    assert client.get("/healthz").json()["vlm"] == "sim oracle"
    data, files = _request(obs, sc.instruction)
    r = client.post("/ground", data=data, files=files)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["names"][0] == sc.target and not body["rejected"] and body["vlm"] == "sim oracle"
    assert body["base"]["selection"][sc.target]
    img = cv2.imdecode(np.frombuffer(base64.b64decode(body["base"]["policy_png"]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (224, 224, 3)
    calls = body["vlm_calls"]
    data["reset"] = "false"
    r2 = client.post("/ground", data=data, files=files)
    assert r2.status_code == 200 and r2.json()["vlm_calls"] == calls  # gated: a static scene needs no call
    assert "/ground" in client.get("/openapi.json").json()["paths"]


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("base_K", "[[1, 0], [0, 1]]", "base_K"),
    ("q", "[1, 2]", "q"),
    ("base_depth", ("d.npy", _npy(np.zeros((3, 3), np.float32))), "does not match"),
    ("wrist_rgb", ("x.png", b"not an image"), "wrist_rgb"),
    ("base_depth", ("d.npy", b"\x93NUMPY garbage"), "base_depth"),
])
def test_service_rejects_bad_input_clearly(scene, field: str, value, needle: str) -> None:  # noqa: ANN001
    sc, obs = scene
    client = TestClient(create_service(segmenter="sim", vlm="oracle", depth="sensor"))
    data, files = _request(obs, sc.instruction, **{field: value})
    r = client.post("/ground", data=data, files=files)
    assert r.status_code == 422, r.text
    assert needle in r.text


def test_step_without_start_is_a_conflict(scene) -> None:  # noqa: ANN001
    sc, obs = scene
    client = TestClient(create_service(segmenter="sim", vlm="oracle", depth="sensor"))
    data, files = _request(obs, sc.instruction, reset="false", session="never-started")
    r = client.post("/ground", data=data, files=files)
    assert r.status_code == 409 and "reset=true" in r.text
