"""The command-line contracts other tools rely on, run in-process on the shared world."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from obeyed_core import cli
from obeyed_core.cli import common  # noqa: F401  (cli.common is patched below)

pytestmark = pytest.mark.sim


@pytest.fixture
def shared_world(sim_world, monkeypatch):  # noqa: ANN001, ANN201
    monkeypatch.setattr(cli.common, "world", lambda args: sim_world)
    return sim_world


def _last_json(capsys) -> dict:  # noqa: ANN001
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_render_then_ground_writes_the_contract_files(shared_world, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    scene = tmp_path / "scene"
    assert cli.main(["sim", "render", "--scenario", "distractors", "--k", "4", "--seed", "3", "--out", str(scene)]) == 0
    meta = json.loads((scene / "scene.json").read_text())
    for key in ("instruction", "target", "objects", "cameras", "segmentation"):
        assert key in meta
    assert {o["name"] for o in meta["objects"]} >= {meta["target"], "grey bin"}
    assert np.load(scene / "base_depth.npy").dtype == np.float32
    assert np.load(scene / "wrist_seg.npy").dtype == np.int32
    out = tmp_path / "g"
    assert cli.main(["ground", "--scene", str(scene), "--instruction", meta["instruction"], "--out", str(out),
                     "--crossview", "geometric"]) == 0
    for f in ("base_som.png", "wrist_som.png", "base_grounded.png", "wrist_grounded.png", "base_224.png",
              "wrist_224.png", "selections.json", "timings.json"):
        assert (out / f).is_file(), f
    sel = json.loads((out / "selections.json").read_text())
    assert set(sel) >= {"names", "views", "rejected", "reason", "vlm_label", "vlm_replies", "timings_ms"}
    assert sel["vlm_label"] == "sim oracle" and sel["names"][0] == meta["target"]
    assert sel["views"]["base"]["marks"][meta["target"]]
    assert cv2.imread(str(out / "base_224.png")).shape == (224, 224, 3)


def test_ground_reports_a_missing_scene_clearly(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    rc = cli.main(["ground", "--scene", str(tmp_path / "nope"), "--instruction", "x", "--out", str(tmp_path)])
    assert rc == 2
    assert "error" in capsys.readouterr().err


def test_eval_grounding_last_line(shared_world, capsys) -> None:  # noqa: ANN001
    assert cli.main(["eval", "grounding", "--scenario", "absent", "--episodes", "1", "--seed", "0",
                     "--max-steps", "20"]) == 0
    res = _last_json(capsys)
    assert set(res) >= {"episodes", "base_target_accuracy", "wrist_target_iou_median", "wrist_frames_iou_ge_0_8",
                        "rejection_accuracy", "vlm_calls_per_episode"}
    assert res["episodes"] == 1 and res["rejection_accuracy"] == 1.0


def test_demo_records_and_catalog_lists(shared_world, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    eps = tmp_path / "eps"
    assert cli.main(["sim", "demo", "--scenario", "absent", "--episodes", "2", "--seed", "0",
                     "--record", str(eps)]) == 0
    res = _last_json(capsys)
    assert res["episodes"] == 2 and res["successes"] == 2 and len(res["ci95"]) == 2
    files = sorted(eps.glob("*.mcap"))
    assert len(files) == 2
    from obeyed_core.record.reader import EpisodeReader

    reader = EpisodeReader(files[0])
    assert {"/base/grounded", "/wrist/grounded", "/base/marks", "/grounding"} <= set(reader.topics)
    assert reader.frame(0).grounding.rejected is True  # absent: the watcher grounder rejected it
    assert cli.main(["episodes", "list", str(eps)]) == 0
    assert _last_json(capsys)["ok"] == 2
