"""OpenAI-compatible chat completions over httpx: how vLLM and SGLang serve Qwen3-VL (docs/platform-notes.md, VLM serving).

``POST {base_url}/chat/completions`` with user content as a list of ``text`` and ``image_url`` parts, the
images as base64 PNG data URLs in prompt order (PNG: lossless, so set-of-mark digits stay sharp).
Greedy decoding (temperature 0) so a grounding answer is reproducible. Timeouts, connection errors and
5xx answers are retried with exponential backoff; a 4xx is the request's fault and fails at once with the
server's own message. Serve multi-image prompts with ``vllm serve ... --limit-mm-per-prompt`` set.
"""

from __future__ import annotations

import base64
import io
import logging
import os
import time
from typing import Any

import httpx
import numpy as np
from PIL import Image

from obeyed_core.vlm.base import ImagePart, Message, TextPart, VlmError

log = logging.getLogger(__name__)

API_KEY_ENV = "OBEYED_VLM_API_KEY"


class OpenAIVlm:
    """A VlmClient for an OpenAI-compatible server.

    Args:
        base_url: the API root, e.g. ``http://127.0.0.1:8000/v1``.
        model: the served model name; None asks ``GET /models`` on first use and takes the first entry.
        api_key: bearer token; None reads ``$OBEYED_VLM_API_KEY`` (vLLM's default "EMPTY" when unset).
        timeout_s: per-request timeout.
        tries: attempts per call (>= 1) for retryable failures.
        backoff_s: wait before the second attempt; doubles after each failure.
    """

    def __init__(
        self,
        base_url: str,
        *,
        model: str | None = None,
        api_key: str | None = None,
        timeout_s: float = 60.0,
        tries: int = 3,
        backoff_s: float = 0.5,
    ) -> None:
        if tries < 1:
            raise ValueError(f"tries must be >= 1, got {tries}")
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.tries = tries
        self.backoff_s = backoff_s
        key = api_key if api_key is not None else os.environ.get(API_KEY_ENV, "EMPTY")
        self._http = httpx.Client(timeout=timeout_s, headers={"Authorization": f"Bearer {key}"})

    @property
    def label(self) -> str:
        return f"openai:{self.base_url}" + (f"#{self.model}" if self.model else "")

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> OpenAIVlm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def resolve_model(self) -> str:
        """The model name: the configured one, else the first entry of ``GET /models``."""
        if self.model:
            return self.model
        body = self._request("GET", "/models", None)
        try:
            model = str(body["data"][0]["id"])
        except (KeyError, IndexError, TypeError) as e:
            raise VlmError(f"{self.label}: GET /models returned no model ({_short(body)})") from e
        self.model = model
        log.info("VLM server %s serves %s", self.base_url, model)
        return model

    def chat(self, messages: list[Message], *, max_tokens: int = 256) -> str:
        payload = {
            "model": self.resolve_model(),
            "messages": [encode_message(m) for m in messages],
            "max_tokens": int(max_tokens),
            "temperature": 0,
        }
        body = self._request("POST", "/chat/completions", payload)
        try:
            content = body["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError) as e:
            raise VlmError(
                f"{self.label}: the answer has no choices[0].message.content ({_short(body)})"
            ) from e
        if isinstance(content, list):  # some servers answer content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        return "" if content is None else str(content)

    def _request(self, method: str, path: str, payload: dict[str, Any] | None) -> Any:
        url = self.base_url + path
        last = ""
        for attempt in range(1, self.tries + 1):
            try:
                resp = self._http.request(method, url, json=payload)
            except httpx.TimeoutException as e:
                last = f"timed out ({type(e).__name__})"
            except httpx.TransportError as e:
                last = f"connection failed ({type(e).__name__}: {e})"
            else:
                if resp.status_code < 400:
                    try:
                        return resp.json()
                    except ValueError as e:
                        raise VlmError(f"{method} {url}: the answer is not JSON ({resp.text[:200]!r})") from e
                message = _server_message(resp)
                if resp.status_code < 500:
                    raise VlmError(f"{method} {url} was rejected (HTTP {resp.status_code}): {message}")
                last = f"server error HTTP {resp.status_code}: {message}"
            if attempt < self.tries:
                wait = self.backoff_s * 2 ** (attempt - 1)
                log.warning(
                    "%s %s: %s; retrying in %.2f s (%d/%d)", method, url, last, wait, attempt, self.tries
                )
                time.sleep(wait)
        raise VlmError(f"{method} {url} failed after {self.tries} tries: {last}")


def encode_message(m: Message) -> dict[str, Any]:
    """One chat message in the OpenAI format; `hints` are never sent. Text-only turns are plain strings."""
    if all(isinstance(p, TextPart) for p in m.parts):
        return {"role": m.role, "content": m.text}
    content: list[dict[str, Any]] = []
    for p in m.parts:
        if isinstance(p, ImagePart):
            content.append({"type": "image_url", "image_url": {"url": png_data_url(p.image)}})
        else:
            content.append({"type": "text", "text": p.text})
    return {"role": m.role, "content": content}


def png_data_url(image: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _server_message(resp: httpx.Response) -> str:
    """The error text of an OpenAI-style ({"error": {"message"}}), vLLM-style or FastAPI error body."""
    try:
        body = resp.json()
    except ValueError:
        return resp.text[:300] or resp.reason_phrase
    if isinstance(body, dict):
        err = body.get("error")
        if isinstance(err, dict) and err.get("message"):
            return str(err["message"])[:300]
        for key in ("message", "detail", "error"):
            if body.get(key):
                return str(body[key])[:300]
    return _short(body)


def _short(body: Any) -> str:
    text = repr(body)
    return text if len(text) <= 200 else text[:200] + "…"
