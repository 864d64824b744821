"""The Rollouts tab lists a dataset's episodes beside the recorded ones and opens them like recordings."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import viser
from conftest import EPISODES

from app.rollouts import CHOOSE, DATASET_PREFIX, RolloutBrowser


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_browser_opens_dataset_episodes(make_dataset, tmp_path: Path) -> None:
    root = make_dataset("v3.0")
    srv = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        tabs = srv.gui.add_tab_group()
        b = RolloutBrowser(srv, tmp_path / "episodes", tabs, dataset=root)
        try:
            options = b.episode_dd.options
            assert options[0] == CHOOSE and b.current is None  # listing opens nothing by itself
            names = options[1:]
            assert len(names) == len(EPISODES) and all(n.startswith(DATASET_PREFIX) for n in names)
            assert names[1] == f"{DATASET_PREFIX}1: {EPISODES[1][1]} ({EPISODES[1][0]} frames)"
            b.episode_dd.value = names[2]  # the dropdown's callback opens it
            assert b.current is not None and len(b.current.reader) == EPISODES[2][0]
            assert "**Task:** pick up the red cube" in b.meta_md.content
            assert len(b._plots) == 2  # state and action charts
            fr = b.frame(3)
            assert fr is not None and fr.base.rgb is not None and fr.action is not None
            np.testing.assert_allclose(fr.action - fr.q, 0.5, atol=1e-6)
            b.show(3)
            assert "**Frame** 3 / 4" in b.time_md.content
            b.dataset.sidecar.set_episode(2, flag="review", note="slow start")
            b.episode_dd.value = names[0]
            b.episode_dd.value = names[2]
            assert (b.flag.value, b.note.value) == ("review", "slow start")  # shown again when reopened
        finally:
            b.stop()
    finally:
        srv.stop()
