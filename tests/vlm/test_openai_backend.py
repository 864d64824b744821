"""The OpenAI-compatible backend against a real local HTTP server (FastAPI + uvicorn in a thread)."""

from __future__ import annotations

import asyncio
import base64
import io
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from PIL import Image

from obeyed_core.vlm import VlmError, make_vlm, match_crossview, parse_instruction, select_base, user
from obeyed_core.vlm.openai import OpenAIVlm

MODEL = "Qwen/Qwen3-VL-8B-Instruct"


@dataclass
class FakeServer:
    """Scripted replies, one per chat request ("ok:<text>", "sleep:<s>", "500", "400"); requests are kept."""

    url: str
    script: list[str] = field(default_factory=list)
    requests: list[dict[str, Any]] = field(default_factory=list)
    headers: list[dict[str, str]] = field(default_factory=list)
    model_lists: int = 0


def _app(state: FakeServer) -> FastAPI:
    app = FastAPI()

    @app.get("/v1/models")
    async def models() -> dict[str, Any]:
        state.model_lists += 1
        return {"object": "list", "data": [{"id": MODEL, "object": "model"}, {"id": "other"}]}

    @app.post("/v1/chat/completions")
    async def chat(request: Request) -> Any:
        state.requests.append(await request.json())
        state.headers.append(dict(request.headers))
        step = state.script.pop(0) if state.script else "ok:{}"
        if step.startswith("sleep:"):
            await asyncio.sleep(float(step.split(":", 1)[1]))
            step = "ok:too late"
        if step == "500":
            return JSONResponse(
                {"error": {"message": "CUDA out of memory", "type": "InternalServerError"}}, 500
            )
        if step == "400":
            msg = "At most 1 image(s) may be provided in one request."
            return JSONResponse({"error": {"message": msg, "type": "BadRequestError", "code": 400}}, 400)
        text = step.split(":", 1)[1]
        return {
            "id": "x",
            "object": "chat.completion",
            "choices": [{"index": 0, "message": {"role": "assistant", "content": text}}],
        }

    return app


@pytest.fixture(scope="module")
def live() -> Iterator[FakeServer]:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    state = FakeServer(f"http://127.0.0.1:{port}/v1")
    server = uvicorn.Server(uvicorn.Config(_app(state), log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        assert time.monotonic() < deadline, "test server did not start"
        time.sleep(0.01)
    yield state
    server.should_exit = True
    thread.join(5)
    sock.close()


@pytest.fixture
def server(live: FakeServer) -> FakeServer:
    live.script.clear()
    live.requests.clear()
    live.headers.clear()
    live.model_lists = 0
    return live


def _decode(url: str) -> np.ndarray:
    head, data = url.split(",", 1)
    assert head == "data:image/png;base64"
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB"))


def _images(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [rng.integers(0, 256, (20 + 7 * i, 30 + 5 * i, 3), dtype=np.uint8) for i in range(n)]


def test_multi_image_request_shape(server: FakeServer, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OBEYED_VLM_API_KEY", "sekrit")
    client = make_vlm(f"openai:{server.url}")
    assert isinstance(client, OpenAIVlm)
    refs_img = _images(np.random.default_rng(0), 3)
    server.script.append('ok:{"ketchup bottle": [2], "grey bin": [1]}')
    refs = [("ketchup bottle", refs_img[0]), ("grey bin", refs_img[1])]
    marks, raw = match_crossview(client, refs, refs_img[2], [1, 2, 3], hints={"labels": {1: "SECRET-TRUTH"}})
    assert marks == {"ketchup bottle": [2], "grey bin": [1]}
    assert raw == '{"ketchup bottle": [2], "grey bin": [1]}'

    assert server.model_lists == 1 and client.label == f"openai:{server.url}#{MODEL}"
    body = server.requests[0]
    assert body["model"] == MODEL and body["temperature"] == 0 and body["max_tokens"] > 0
    assert server.headers[0]["authorization"] == "Bearer sekrit"
    assert "SECRET-TRUTH" not in str(body)  # hints never leave the process
    system, prompt = body["messages"]
    assert system["role"] == "system" and isinstance(system["content"], str)
    kinds = [p["type"] for p in prompt["content"]]
    assert kinds == ["text", "text", "image_url", "text", "image_url", "text", "image_url", "text"]
    sent = [_decode(p["image_url"]["url"]) for p in prompt["content"] if p["type"] == "image_url"]
    assert len(sent) == 3
    for got, want in zip(sent, refs_img, strict=True):  # in prompt order, pixel-exact (PNG)
        np.testing.assert_array_equal(got, want)
    texts = [p["text"] for p in prompt["content"] if p["type"] == "text"]
    assert '"ketchup bottle"' in texts[1] and '"grey bin"' in texts[2] and "1, 2, 3" in texts[-1]


def test_configured_model_skips_the_model_list(server: FakeServer) -> None:
    client = make_vlm(f"openai:{server.url}#my-model")
    server.script.append('ok:["ketchup bottle", "grey bin"]')
    names, _ = parse_instruction(client, "place the ketchup bottle in the bin")
    assert names == ["ketchup bottle", "grey bin"]
    assert server.model_lists == 0 and server.requests[0]["model"] == "my-model"
    assert client.label == f"openai:{server.url}#my-model"
    # A language-only turn is sent as plain text content.
    assert all(isinstance(m["content"], str) for m in server.requests[0]["messages"])


def test_malformed_answer_is_parsed(server: FakeServer) -> None:
    client = OpenAIVlm(server.url, model="m")
    server.script.append("ok:Sure!\n```json\n{'Ketchup': [2,], grey bin: 'mark 3'\n```")
    img = _images(np.random.default_rng(1), 1)[0]
    marks, raw = select_base(client, img, ["ketchup bottle", "grey bin"], [1, 2, 3])
    assert marks == {"ketchup bottle": [2], "grey bin": [3]}
    assert raw.startswith("Sure!")


def test_timeout_then_success_is_retried(server: FakeServer) -> None:
    client = OpenAIVlm(server.url, model="m", timeout_s=0.3, tries=3, backoff_s=0.01)
    server.script += ["sleep:1.0", "ok:fine"]
    assert client.chat([user("hi")]) == "fine"
    assert len(server.requests) == 2


def test_persistent_500_raises_after_all_tries(server: FakeServer) -> None:
    client = OpenAIVlm(server.url, model="m", tries=3, backoff_s=0.01)
    server.script += ["500"] * 5
    with pytest.raises(VlmError, match=r"after 3 tries.*500.*CUDA out of memory"):
        client.chat([user("hi")])
    assert len(server.requests) == 3


def test_4xx_is_not_retried_and_shows_the_server_message(server: FakeServer) -> None:
    client = OpenAIVlm(server.url, model="m", tries=3, backoff_s=0.01)
    server.script += ["400", "ok:never"]
    with pytest.raises(VlmError, match=r"HTTP 400.*At most 1 image"):
        client.chat([user("hi")])
    assert len(server.requests) == 1


def test_connection_refused_is_a_vlm_error() -> None:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()  # nothing listens here now
    client = OpenAIVlm(f"http://127.0.0.1:{port}/v1", model="m", tries=2, backoff_s=0.01)
    with pytest.raises(VlmError, match=r"failed after 2 tries: connection failed"):
        client.chat([user("hi")])
