"""The YOLO path with REAL ultralytics: sim demos recorded -> `export seg` -> `train seg` (one epoch, 160 px)
-> predict with best.pt -> `--segmenter yolo:best.pt` through the PerceptionGrounder and `obeyed ground`;
resume after an interruption. Offline: nothing may reach the network (sockets are refused)."""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path

import pytest

from obeyed_core import cli

pytest.importorskip("ultralytics", reason="the `yolo` extra is not installed")
pytestmark = [pytest.mark.sim, pytest.mark.yolo]

TRAIN_FLAGS = ["--epochs", "1", "--imgsz", "160", "--batch", "4", "--workers", "0", "--device", "cpu"]


@pytest.fixture
def no_network(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any connection attempt (font download, hub check, pip) fails the test."""

    def refuse(*a, **k):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError(f"network access attempted: {a[1:] if len(a) > 1 else a}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


@pytest.fixture(scope="module")
def export(sim_world, tmp_path_factory: pytest.TempPathFactory) -> Path:  # noqa: ANN001
    """Two short expert demos recorded with `obeyed sim demo --record`, exported as YOLO-seg."""
    root = tmp_path_factory.mktemp("yolo")
    mp = pytest.MonkeyPatch()
    mp.setattr(cli.common, "world", lambda args: sim_world)
    try:
        assert cli.main(["sim", "demo", "--scenario", "distractors", "--k", "1", "--seed", "40", "--episodes", "2",
                         "--max-steps", "4", "--no-ground", "--record", str(root / "episodes")]) == 0
    finally:
        mp.undo()
    assert cli.main(["export", "seg", "--episodes", str(root / "episodes"), "--out", str(root / "export"),
                     "--format", "yolo", "--val-fraction", "0.5"]) == 0
    return root / "export"


def _last_json(capsys: pytest.CaptureFixture[str]) -> dict:
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_train_predict_and_ground_with_a_real_model(export: Path, sim_world, tmp_path: Path,  # noqa: ANN001
                                                    capsys: pytest.CaptureFixture[str], no_network: None,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    from obeyed_core.pipeline import PerceptionGrounder
    from obeyed_core.segment import make_segmenter
    from obeyed_core.sim.scenarios import sample_scenario

    capsys.readouterr()
    assert cli.main(["train", "seg", "--data", str(export), "--project", str(tmp_path / "runs"), *TRAIN_FLAGS]) == 0
    captured = capsys.readouterr()
    res = json.loads(captured.out.strip().splitlines()[-1])  # ultralytics' own lines went to stderr
    assert len(captured.out.strip().splitlines()) == 1, captured.out[:500]
    assert "Epoch" in captured.err
    best = Path(res["best"])
    assert best.is_file() and best.parent == tmp_path / "runs" / "train" / "weights"
    card = json.loads(Path(res["model_card"]).read_text())
    assert card["classes"] == {"0": "robot_arm", "1": "object"}
    assert (card["epochs"], card["epochs_completed"], card["imgsz"], card["device"]) == (1, 1, 160, "cpu")
    assert 0.0 <= card["metrics"]["mask_mAP50"] <= 1.0 and card["training_time_s"] > 0
    assert card["versions"]["ultralytics"] and (best.parent / "model_card.md").read_text().startswith("# Model")

    seg = make_segmenter(f"yolo:{best}")
    scenario = sample_scenario("distractors", k=1, seed=41)
    sim_world.reset(scenario)
    obs = sim_world.observe(scenario.instruction)
    props = seg.segment(obs.base, obs.q)  # a one-epoch model may find nothing; the shapes must still hold
    assert props.masks.shape[1:] == (obs.base.height, obs.base.width)
    assert set(props.classes) <= {"robot_arm", "object"}

    grounder = PerceptionGrounder(segmenter=f"yolo:{best}", vlm="oracle", depth="sim")
    g = grounder.begin(scenario.instruction).step(obs)
    assert grounder.segmenter.name == f"yolo:{best}"
    assert g.base.proposals.masks.shape[1:] == (obs.base.height, obs.base.width)
    grounder.close()

    monkeypatch.setattr(cli.common, "world", lambda args: sim_world)
    scene, out = tmp_path / "scene", tmp_path / "g"
    assert cli.main(["sim", "render", "--scenario", "distractors", "--k", "1", "--seed", "41", "--out", str(scene)]) == 0
    assert cli.main(["ground", "--scene", str(scene), "--segmenter", f"yolo:{best}", "--out", str(out),
                     "--crossview", "geometric"]) == 0
    assert json.loads((out / "selections.json").read_text())["vlm_label"] == "sim oracle"

    # A missing weights file, a file that is no checkpoint, and a missing extra: one line each, exit 2.
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    capsys.readouterr()
    for spec, why in ((f"yolo:{tmp_path / 'none.pt'}", "no such weights file"), (f"yolo:{junk}", "not a YOLO")):
        assert cli.main(["ground", "--scene", str(scene), "--segmenter", spec, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("obeyed: error:") and why in err and err.count("\n") == 1, err
    monkeypatch.setitem(sys.modules, "ultralytics", None)
    assert cli.main(["ground", "--scene", str(scene), "--segmenter", f"yolo:{best}", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "`yolo` extra" in err and "pip install" in err and err.count("\n") == 1, err


def test_resume_after_an_interruption_finishes_the_run(export: Path, tmp_path: Path, no_network: None) -> None:
    from obeyed_core.train import read_results_csv, train_seg

    def interrupt(trainer) -> None:  # noqa: ANN001
        if trainer.epoch == 0:
            raise KeyboardInterrupt

    kw = {"epochs": 2, "imgsz": 160, "batch": 4, "workers": 0, "device": "cpu", "project": tmp_path}
    with pytest.raises(KeyboardInterrupt):
        train_seg(export, **kw, callbacks={"on_fit_epoch_end": interrupt})
    run = tmp_path / "train"
    assert (run / "weights" / "last.pt").is_file() and len(read_results_csv(run)) == 1
    with pytest.raises(FileExistsError, match="--resume"):
        train_seg(export, **kw)
    res = train_seg(export, project=tmp_path, device="cpu", workers=0, resume=True)
    assert res.save_dir == run and res.best is not None
    assert [r["epoch"] for r in read_results_csv(run)] == [1.0, 2.0]
    card = json.loads(res.card.read_text())
    assert card["resumed"] and (card["epochs"], card["epochs_completed"]) == (2, 2)
