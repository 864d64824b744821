"""Links out of the episodes folder are refused: an `.annotations` link, a linked view folder, a linked
episode file, a linked export folder; and an atomic write makes its rename durable (directory fsync)."""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path

import annotation_episodes
import numpy as np
import pytest
from fastapi.testclient import TestClient

from obeyed_core import atomic
from obeyed_core.annotate.store import AnnotationStore, Instance
from obeyed_core.atomic import OutsideFolderError
from obeyed_core.masks import rle_uncompressed
from obeyed_core.record import list_episodes

H, W = 48, 64


def _inst() -> list[Instance]:
    m = np.zeros((H, W), bool)
    m[5:20, 5:30] = True
    return [Instance(1, "object", "apple", m)]


@pytest.fixture
def layout(tmp_path: Path) -> tuple[Path, Path]:
    eps, outside = tmp_path / "episodes", tmp_path / "outside"
    eps.mkdir()
    outside.mkdir()
    (eps / "ep0.mcap").write_bytes(b"\x89MCAP0\r\n not touched")
    return eps, outside


def test_an_annotations_link_out_of_the_folder_is_refused(layout: tuple[Path, Path]) -> None:
    eps, outside = layout
    (eps / "ep0.annotations").symlink_to(outside, target_is_directory=True)
    store = AnnotationStore(eps / "ep0.mcap")
    with pytest.raises(OutsideFolderError, match="outside"):
        store.save("base", 0, _inst(), base_revision=0, width=W, height=H)
    with pytest.raises(OutsideFolderError):
        store.load("base", 0)
    assert list(outside.iterdir()) == []


def test_a_view_folder_linked_out_is_refused(layout: tuple[Path, Path]) -> None:
    eps, outside = layout
    (eps / "ep0.annotations").mkdir()
    (eps / "ep0.annotations" / "base").symlink_to(outside, target_is_directory=True)
    with pytest.raises(OutsideFolderError):
        AnnotationStore(eps / "ep0.mcap").save("base", 0, _inst(), base_revision=0, width=W, height=H)
    assert list(outside.iterdir()) == []


def test_a_link_inside_the_folder_still_works(layout: tuple[Path, Path]) -> None:
    eps, _ = layout
    (eps / "real.annotations").mkdir()
    (eps / "ep0.annotations").symlink_to(eps / "real.annotations", target_is_directory=True)
    rec = AnnotationStore(eps / "ep0.mcap").save("base", 0, _inst(), base_revision=0, width=W, height=H)
    assert rec.revision == 1 and (eps / "real.annotations" / "base" / "000000.json").is_file()


def test_linked_episode_files_out_of_the_folder_are_refused(layout: tuple[Path, Path],
                                                            annotation_client: Callable[..., TestClient]) -> None:
    eps, outside = layout
    (outside / "far.mcap").write_bytes((eps / "ep0.mcap").read_bytes())
    (eps / "far.mcap").symlink_to(outside / "far.mcap")
    row = {s.name: s for s in list_episodes(eps)}["far"]
    assert row.status == "corrupt" and "outside" in row.error
    client = annotation_client(eps, raise_server_exceptions=False)
    r = client.get("/api/annotate/episodes/far")
    assert r.status_code == 404 and "outside" in r.json()["detail"]


def test_a_save_through_an_annotations_link_is_403_and_writes_nothing(
        tmp_path: Path, annotation_client: Callable[..., TestClient]) -> None:
    client = annotation_client(annotation_episodes.record_demo_episodes(tmp_path))
    outside = tmp_path / "outside"
    outside.mkdir()
    (tmp_path / "episodes" / "demo.annotations").symlink_to(outside, target_is_directory=True)
    m = np.zeros((annotation_episodes.H, annotation_episodes.W), bool)
    m[1:5, 1:5] = True
    body = {"base_revision": 0, "instances": [{"id": 1, "class": "object", "rle": rle_uncompressed(m)}]}
    r = client.put(annotation_episodes.FRAME, json=body)
    assert r.status_code == 403 and "outside" in r.json()["detail"]
    assert list(outside.iterdir()) == []


def test_an_export_folder_linked_out_is_refused(tmp_path: Path) -> None:
    from obeyed_core.export.seg import export_seg

    eps, outside = tmp_path / "episodes", tmp_path / "outside"
    eps.mkdir()
    outside.mkdir()
    (tmp_path / "exports").mkdir()
    (tmp_path / "exports" / "run").symlink_to(outside, target_is_directory=True)
    with pytest.raises(OutsideFolderError):
        export_seg(eps, tmp_path / "exports" / "run", overwrite=True, progress=False)
    assert list(outside.iterdir()) == []


def test_atomic_write_fsyncs_the_folder_after_the_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[tuple[bool, bool]] = []  # (is a directory, the new name was already in place)
    real = os.fsync
    target = tmp_path / "sub" / "f.json"

    def spy(fd: int) -> None:
        synced.append((stat.S_ISDIR(os.fstat(fd).st_mode), target.exists()))
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", spy)
    atomic.write_json(target, {"a": 1})
    assert synced[0] == (False, False)  # the file's data, before the rename
    assert (True, True) in synced[1:]  # then its folder, after the rename


def test_one_linked_annotations_folder_does_not_break_the_list(
        tmp_path: Path, annotation_client: Callable[..., TestClient]) -> None:
    client = annotation_client(annotation_episodes.record_demo_episodes(tmp_path))
    (tmp_path / "outside").mkdir()
    (tmp_path / "episodes" / "demo.annotations").symlink_to(tmp_path / "outside", target_is_directory=True)
    r = client.get("/api/annotate/episodes")
    assert r.status_code == 200 and [e["name"] for e in r.json()["episodes"]] == ["sim"]
