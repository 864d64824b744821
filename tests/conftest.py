"""Shared fixtures. The SAPIEN world is built once per test process: its first frame costs ~10 s of
pipeline compilation, and deciding twice per process whether rendering is on can crash (docs/platform-notes.md, SAPIEN on CPU)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from fastapi.testclient import TestClient

    from obeyed_core.sim.world import SimWorld


@pytest.fixture(scope="session")
def sim_world(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimWorld]:
    """One 720 x 540 minimal-shader SimWorld for the whole session; tests `reset()` it to their scenario."""
    from obeyed_core.sim.world import SimWorld, WorldConfig

    world = SimWorld(WorldConfig(width=720, height=540, shader="minimal",
                                 assets_dir=tmp_path_factory.mktemp("robot_assets")))
    yield world


@pytest.fixture
def annotation_client(tmp_path: Path) -> Callable[..., TestClient]:
    """Make a TestClient of the annotation router alone over an episodes folder (exports under tmp_path)."""
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from app.annotate import create_annotation_router

    def make(episodes: Path, *, raise_server_exceptions: bool = True) -> TestClient:
        app = FastAPI()
        app.include_router(create_annotation_router(episodes, exports_dir=tmp_path / "exports"))
        return TestClient(app, raise_server_exceptions=raise_server_exceptions)

    return make
