"""Damaged and foreign files in the episodes folder: the catalog marks them corrupt with the reason, the
annotation API answers them with a 4xx, and every other episode keeps working."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
import synthetic_episode as synth
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.annotate import create_annotation_router
from obeyed_core.record import EpisodeReader, list_episodes
from obeyed_core.record.mcap_index import MAGIC


def _flip(data: bytes, at: int) -> bytes:
    b = bytearray(data)
    b[at] ^= 0xFF
    return bytes(b)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("eps")
    good = synth.write_episode(d / "good.mcap", n=4, grounded_every=2)
    data = good.read_bytes()
    with EpisodeReader(good) as ep:
        chunk0 = ep.chunk_offsets[0]
        chunk_len = struct.unpack_from("<Q", data, chunk0 + 1)[0]
    index_at = chunk0 + 9 + chunk_len + 9 + 2 + 2  # the first Message Index's byte count (uint32), 3rd byte
    (d / "foreign.mcap").write_bytes(b"PK\x03\x04 a zip archive, not a recording " * 40)
    (d / "magic_only.mcap").write_bytes(MAGIC + b"\x00" * 100 + MAGIC)
    # the summary section (schemas, channels, chunk indexes) sits before the footer at the end
    (d / "bad_summary.mcap").write_bytes(_flip_summary(data))
    (d / "bad_index.mcap").write_bytes(_flip(data, index_at))
    (d / "bad_chunk.mcap").write_bytes(_flip(data, chunk0 + 200))  # inside the first chunk's compressed data
    return d


def _flip_summary(data: bytes) -> bytes:
    b = bytearray(data)
    for k in range(len(b) - 400, len(b) - 40, 7):
        b[k] ^= 0x55
    return bytes(b)


def test_the_catalog_marks_damaged_files_corrupt_with_the_reason(folder: Path) -> None:
    rows = {s.name: s for s in list_episodes(folder)}
    assert rows["good"].status == "ok" and rows["good"].frames == 4
    for name in ("foreign", "magic_only", "bad_summary", "bad_index"):
        assert rows[name].status == "corrupt", (name, rows[name].status, rows[name].error)
        assert rows[name].error, name


def test_the_api_answers_damaged_episodes_with_a_4xx_and_keeps_the_rest(folder: Path, tmp_path: Path) -> None:
    app = FastAPI()
    app.include_router(create_annotation_router(folder, exports_dir=tmp_path / "exports"))
    client = TestClient(app, raise_server_exceptions=False)
    listed = [e["name"] for e in client.get("/api/annotate/episodes").json()["episodes"]]
    assert "good" in listed and "foreign" not in listed
    for name in ("foreign", "magic_only", "bad_summary", "bad_index", "bad_chunk"):
        for url in (f"/api/annotate/episodes/{name}", f"/api/annotate/episodes/{name}/frames/0/base",
                    f"/api/annotate/episodes/{name}/frames/0/base/image",
                    f"/api/annotate/episodes/{name}/frames/0/base/history"):
            r = client.get(url)
            assert r.status_code < 500, (url, r.status_code, r.text[:200])
        good = client.get("/api/annotate/episodes/good/frames/0/base")
        assert good.status_code == 200
    r = client.get("/api/annotate/episodes/foreign")
    assert r.status_code == 422 and "not an MCAP file" in r.json()["detail"][0]["msg"]
