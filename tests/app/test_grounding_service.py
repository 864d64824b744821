"""`obeyed serve grounding`: real frames in, grounded views out; bad input gets a clear 4xx."""

from __future__ import annotations

import base64
import io
import json
import struct
import threading
import zlib

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.grounding_service import create_service
from obeyed_core.pipeline import GrounderConfig
from obeyed_core.sim.scenarios import sample_scenario
from obeyed_core.types import Proposals

LOCAL = "http://127.0.0.1"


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


@pytest.mark.sim
def test_service_grounds_and_steps_a_session(scene) -> None:  # noqa: ANN001
    sc, obs = scene
    client = TestClient(create_service(segmenter="sim", vlm="oracle", depth="sensor"), base_url=LOCAL)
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
    assert body["gate_state"] == {"base": "regrounded", "wrist": "regrounded"}
    assert r2.json()["gate_state"]["base"] == "tracked" and r2.json()["gate_reason"] == ""
    assert "/ground" in client.get("/openapi.json").json()["paths"]


@pytest.mark.sim
@pytest.mark.parametrize(("field", "value", "needle"), [
    ("base_K", "[[1, 0], [0, 1]]", "base_K"),
    ("q", "[1, 2]", "q"),
    ("base_depth", ("d.npy", _npy(np.zeros((3, 3), np.float32))), "does not match"),
    ("wrist_rgb", ("x.png", b"not an image"), "wrist_rgb"),
    ("base_depth", ("d.npy", b"\x93NUMPY garbage"), "base_depth"),
])
def test_service_rejects_bad_input_clearly(scene, field: str, value, needle: str) -> None:  # noqa: ANN001
    sc, obs = scene
    client = TestClient(create_service(segmenter="sim", vlm="oracle", depth="sensor"), base_url=LOCAL)
    data, files = _request(obs, sc.instruction, **{field: value})
    r = client.post("/ground", data=data, files=files)
    assert r.status_code == 422, r.text
    assert needle in r.text


@pytest.mark.sim
def test_step_without_start_is_a_conflict(scene) -> None:  # noqa: ANN001
    sc, obs = scene
    client = TestClient(create_service(segmenter="sim", vlm="oracle", depth="sensor"), base_url=LOCAL)
    data, files = _request(obs, sc.instruction, reset="false", session="never-started")
    r = client.post("/ground", data=data, files=files)
    assert r.status_code == 409 and "reset=true" in r.text


# ------------------------------------------------------------------------------- without the sim: fakes
# Synthetic frames and fake backends: the service's limits, start-up and threading need no renderer.


class FakeSegmenter:
    """No proposals; optionally blocks in segment() until `release` is set (a slow segmenter)."""

    name = "fake"

    def __init__(self, slow: bool = False) -> None:
        self.slow = slow
        self.entered = threading.Event()
        self.release = threading.Event()

    def segment(self, frame, q=None):  # noqa: ANN001, ANN201
        self.entered.set()
        if self.slow:
            self.release.wait(30)
        return Proposals.empty(frame.height, frame.width)


def _synthetic(**over):  # noqa: ANN202
    rgb = np.full((48, 64, 3), 120, np.uint8)
    eye3, eye4 = json.dumps(np.eye(3).tolist()), json.dumps(np.eye(4).tolist())
    files = {"base_rgb": ("b.png", _png(rgb)), "wrist_rgb": ("w.png", _png(rgb)),
             "base_depth": ("bd.npy", _npy(np.ones((48, 64), np.float32))),
             "wrist_depth": ("wd.npy", _npy(np.ones((48, 64), np.float32)))}
    data = {"instruction": "put the ketchup bottle in the grey bin", "base_K": eye3, "wrist_K": eye3,
            "base_T_world_cam": eye4, "wrist_T_world_cam": eye4}
    for k, v in over.items():
        (files if k in files or isinstance(v, tuple) else data)[k] = v
    return data, files


def _fake_client(seg: FakeSegmenter | None = None, **kw) -> TestClient:  # noqa: ANN003
    svc = create_service(segmenter=seg or FakeSegmenter(), vlm="oracle", depth="sensor",
                         config=GrounderConfig(language="rules"), **kw)
    return TestClient(svc, base_url=LOCAL)


def test_fake_backends_ground_a_request() -> None:
    r = _fake_client().post("/ground", data=_synthetic()[0], files=_synthetic()[1])
    assert r.status_code == 200, r.text
    assert r.json()["names"] == ["ketchup bottle", "grey bin"] and r.json()["rejected"]


def _png_header(w: int, h: int) -> bytes:
    """A PNG whose header claims w x h pixels, with one tiny compressed row: a decompression bomb's shape."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))  # noqa: E731
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


@pytest.mark.parametrize(("w", "h"), [(65535, 65535), (20000, 20000), (4097, 16)])
def test_huge_image_header_is_refused_before_decoding(monkeypatch, w: int, h: int) -> None:  # noqa: ANN001
    import app.grounding_service as gs

    def no_decode(*a, **k):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("decoded an image whose header is over the limit")

    monkeypatch.setattr(gs.cv2, "imdecode", no_decode)
    data, files = _synthetic(base_rgb=("bomb.png", _png_header(w, h)))
    r = _fake_client().post("/ground", data=data, files=files)
    assert r.status_code in (413, 422), r.text
    assert "base_rgb" in r.json()["detail"] and f"{w}x{h}" in r.json()["detail"]


def test_npy_header_claiming_a_huge_array_is_refused() -> None:
    head = _npy(np.zeros((20000, 20000, 3), np.uint8)[:1, :1])  # a real header, then patch its shape
    bomb = head.replace(b"(1, 1, 3)", b"(20000, 20000, 3)")
    data, files = _synthetic(wrist_rgb=("w.npy", bomb))
    r = _fake_client().post("/ground", data=data, files=files)
    assert r.status_code in (413, 422) and "wrist_rgb" in r.json()["detail"], r.text


@pytest.mark.parametrize("field", ["seg_ids", "base_K", "q"])
def test_deeply_nested_json_is_refused(field: str) -> None:
    data, files = _synthetic(**{field: "[" * 100_000 + "]" * 100_000})
    r = _fake_client().post("/ground", data=data, files=files)
    assert r.status_code in (413, 422), r.text
    assert field in r.text


def test_unknown_and_oversized_fields_are_refused_without_reading_them() -> None:
    data, files = _synthetic(extra=("big.bin", b"\0" * (8 * 1024 * 1024)))
    r = _fake_client().post("/ground", data=data, files=files)
    assert r.status_code == 422 and "extra" in r.json()["detail"], r.text
    data, files = _synthetic(base_K="[" + "0, " * 100_000 + "0]")
    r = _fake_client().post("/ground", data=data, files=files)
    assert r.status_code == 413 and "base_K" in r.json()["detail"], r.text


def test_declared_body_over_the_limit_is_refused_up_front() -> None:
    import app.grounding_service as gs

    client = _fake_client()
    r = client.post("/ground", content=b"x" * 16, headers={
        "content-type": "multipart/form-data; boundary=zz", "content-length": str(gs.MAX_BODY_BYTES + 1)})
    assert r.status_code == 413


def test_bad_backend_spec_fails_at_start_up() -> None:
    with pytest.raises(ValueError, match="nosuch"):
        create_service(segmenter="nosuch", vlm="oracle", depth="sensor")
    with pytest.raises(ValueError, match="nosuch"):
        create_service(segmenter="tabletop", vlm="nosuch", depth="sensor")


def test_one_vlm_for_every_session(monkeypatch) -> None:  # noqa: ANN001
    import app.grounding_service as gs
    from obeyed_core.vlm.oracle import SimOracleVlm

    built: list[str] = []

    def counting_make_vlm(spec: str):  # noqa: ANN202
        built.append(spec)
        return SimOracleVlm()

    monkeypatch.setattr(gs, "make_vlm", counting_make_vlm)
    svc = create_service(segmenter=FakeSegmenter(), vlm="hf:/models/qwen", depth="sensor",
                         config=GrounderConfig(language="rules"))
    client = TestClient(svc, base_url=LOCAL)
    assert built == ["hf:/models/qwen"]  # loaded at start-up
    for sid in ("a", "b", "c", "d"):
        data, files = _synthetic(session=sid)
        assert client.post("/ground", data=data, files=files).status_code == 200
    assert built == ["hf:/models/qwen"]  # not once per session
    assert client.get("/healthz").json()["ready"] is True


def test_healthz_answers_while_a_slow_grounding_runs() -> None:
    seg = FakeSegmenter(slow=True)
    with _fake_client(seg) as client:
        data, files = _synthetic()
        slow = threading.Thread(target=lambda: client.post("/ground", data=data, files=files))
        slow.start()
        assert seg.entered.wait(20), "the slow request never reached the segmenter"
        timer = threading.Timer(10.0, seg.release.set)  # unblocks a service that blocks its event loop
        timer.start()
        try:
            r = client.get("/healthz")
            answered_while_running = not seg.release.is_set()
        finally:
            seg.release.set()
            timer.cancel()
            slow.join(30)
    assert r.status_code == 200
    assert answered_while_running, "/healthz waited for the slow grounding request: the event loop is blocked"


def test_empty_instruction_names_are_rejected_with_a_reason() -> None:
    data, files = _synthetic(instruction="поставь бутылку в корзину")
    r = _fake_client().post("/ground", data=data, files=files)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["names"] == [] and body["rejected"] and "no object" in body["reason"]
