"""Request limits of the grounding service, enforced while the body streams in (before anything is parsed).

An ASGI middleware for one multipart route: a declared `Content-Length` over the body limit is refused at
once; otherwise each part's headers are read as they arrive, and a part with an unknown field name or more
bytes than its field allows ends the request there (the rest of the body is never read). The route's own
code then only sees bodies that fit.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from python_multipart.multipart import MultipartParser, parse_options_header


class _Refused(Exception):
    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status, self.detail = status, detail


class _PartWatch:
    """Feeds body chunks to a streaming multipart parser that checks each part's name and size."""

    def __init__(self, boundary: bytes, limits: Mapping[str, int]) -> None:
        self.limits = limits
        self._field = b""
        self._headers: dict[bytes, bytes] = {}
        self._name = ""
        self._size = 0
        self.parser = MultipartParser(boundary, callbacks={
            "on_part_begin": self._begin, "on_header_field": self._hfield, "on_header_value": self._hvalue,
            "on_headers_finished": self._headers_done, "on_part_data": self._data})

    def _begin(self) -> None:
        self._headers, self._field, self._name, self._size = {}, b"", "", 0

    def _hfield(self, data: bytes, start: int, end: int) -> None:
        self._field = data[start:end].lower()

    def _hvalue(self, data: bytes, start: int, end: int) -> None:
        self._headers[self._field] = self._headers.get(self._field, b"") + data[start:end]

    def _headers_done(self) -> None:
        _, opts = parse_options_header(self._headers.get(b"content-disposition", b""))
        self._name = opts.get(b"name", b"").decode("utf-8", "replace")
        if self._name not in self.limits:
            raise _Refused(422, f"unknown form field {self._name[:64]!r}; expected {', '.join(self.limits)}")

    def _data(self, data: bytes, start: int, end: int) -> None:
        self._size += end - start
        if self._size > self.limits[self._name]:
            raise _Refused(413, f"{self._name}: larger than {_size(self.limits[self._name])}")

    def feed(self, chunk: bytes) -> None:
        try:
            self.parser.write(chunk)
        except _Refused:
            raise
        except Exception as e:  # noqa: BLE001 - a malformed body is the client's bad input
            raise _Refused(400, f"malformed multipart body ({e})") from e


def _size(n: int) -> str:
    return f"{n // (1024 * 1024)} MB" if n >= 1024 * 1024 else f"{n // 1024} KB"


class UploadLimits:
    """Guard `path` (POST, multipart/form-data): total body ≤ `max_body`, only `limits`' fields, each within
    its own byte limit. Answers 413 / 422 / 400 with a JSON `detail` string."""

    def __init__(self, app: Any, *, path: str, limits: Mapping[str, int], max_body: int) -> None:
        self.app, self.path, self.limits, self.max_body = app, path, dict(limits), max_body

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope.get("path") != self.path or scope.get("method") != "POST":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        try:
            watch = self._watch(headers)
        except _Refused as e:
            await _answer(send, e.status, e.detail)
            return
        if watch is None:  # not multipart: the route's own validation answers (422)
            await self.app(scope, receive, send)
            return
        refused: list[_Refused] = []
        seen = [0]

        async def checked_receive() -> dict[str, Any]:
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                chunk = message.get("body", b"")
                seen[0] += len(chunk)
                try:
                    if seen[0] > self.max_body:
                        raise _Refused(413, f"request body larger than {_size(self.max_body)}")
                    watch.feed(chunk)
                except _Refused as e:
                    refused.append(e)
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: dict[str, Any]) -> None:
            if not refused:
                await send(message)

        try:
            await self.app(scope, checked_receive, guarded_send)
        except Exception:
            if not refused:
                raise
        if refused:
            await _answer(send, refused[0].status, refused[0].detail)

    def _watch(self, headers: dict[str, str]) -> _PartWatch | None:
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            raise _Refused(413, f"request body larger than {_size(self.max_body)}")
        ctype, opts = parse_options_header(headers.get("content-type", ""))
        if ctype != b"multipart/form-data":
            return None
        boundary = opts.get(b"boundary")
        if not boundary:
            raise _Refused(400, "multipart/form-data without a boundary")
        return _PartWatch(boundary, self.limits)


async def _answer(send: Any, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
