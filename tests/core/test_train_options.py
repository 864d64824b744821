"""`train_seg` / `obeyed train seg` options: what reaches ultralytics' train(), and bad values refused early.

A stand-in `ultralytics` module records the train() arguments, so nothing is trained (nor torch imported) here.
"""

from __future__ import annotations

import sys
import types
from pathlib import Path
from typing import Any

import pytest
import yaml

from obeyed_core.extras import ExtraError
from obeyed_core.train import CPU_PRESET, GPU_PRESET, TrainSettings, train_seg


@pytest.fixture
def export(tmp_path: Path) -> Path:
    """The smallest folder `check_dataset` accepts: a data.yaml and one image in each split."""
    root = tmp_path / "export"
    for split in ("train", "val"):
        (root / "images" / split).mkdir(parents=True)
        (root / "images" / split / "a.png").write_bytes(b"png")
    (root / "data.yaml").write_text(yaml.safe_dump({"path": str(root), "train": "images/train",
                                                    "val": "images/val", "names": {0: "robot_arm", 1: "object"}}))
    return root


@pytest.fixture(autouse=True)
def no_torch_import(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stand-in torchvision: importing the real one (and torch) takes minutes on a loaded machine."""
    monkeypatch.setitem(sys.modules, "torchvision", types.ModuleType("torchvision"))


@pytest.fixture
def seen(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> dict[str, Any]:
    """Install a fake ultralytics; returns the dict its YOLO.train() fills with its keyword arguments."""
    got: dict[str, Any] = {}

    class FakeYOLO:
        def __init__(self, model: str, task: str) -> None:
            got["model"] = model

        def train(self, **kw: Any) -> object:
            got["train"] = kw
            save = Path(str(kw["project"])) / str(kw["name"])
            self.trainer = types.SimpleNamespace(save_dir=save)
            return types.SimpleNamespace(results_dict={})

    fake = types.ModuleType("ultralytics")
    fake.YOLO = FakeYOLO  # type: ignore[attr-defined]
    fake.settings = {}  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ultralytics", fake)
    monkeypatch.setenv("YOLO_CONFIG_DIR", str(tmp_path / "cfg"))
    return got


def _train(export: Path, tmp_path: Path, seen: dict[str, Any], **kw: Any) -> dict[str, Any]:
    train_seg(export, project=tmp_path / "runs", name=f"r{len(seen)}", **kw)
    return dict(seen.pop("train"))


def test_cpu_preset_steps_every_batch_caches_in_ram_and_uses_adamw_rate(export: Path, tmp_path: Path,
                                                                        seen: dict[str, Any]) -> None:
    kw = _train(export, tmp_path, seen, device="cpu")
    assert (kw["nbs"], kw["batch"], kw["lr0"], kw["cache"], kw["patience"]) == (8, 8, 0.002, "ram", 100)
    kw = _train(export, tmp_path, seen, device="cpu", batch=16)
    assert kw["nbs"] == 16  # the nominal batch follows --batch: still one optimizer step per batch
    assert "time" not in kw


def test_gpu_preset_keeps_ultralytics_defaults(export: Path, tmp_path: Path, seen: dict[str, Any]) -> None:
    kw = _train(export, tmp_path, seen, device="0")
    assert (kw["nbs"], kw["lr0"], kw["cache"], kw["patience"]) == (64, 0.01, False, 100)
    assert (GPU_PRESET.nbs, CPU_PRESET.nbs) == (64, None)


def test_explicit_options_reach_ultralytics(export: Path, tmp_path: Path, seen: dict[str, Any]) -> None:
    kw = _train(export, tmp_path, seen, device="cpu", epochs=40, imgsz=320, cache="none", patience=0,
                lr0=0.001, nbs=64, hours=1.5, workers=1)
    assert (kw["epochs"], kw["imgsz"], kw["cache"], kw["patience"], kw["lr0"], kw["nbs"], kw["time"],
            kw["workers"]) == (40, 320, False, 0, 0.001, 64, 1.5, 1)
    assert _train(export, tmp_path, seen, device="0", cache="disk")["cache"] == "disk"


@pytest.mark.parametrize(("kw", "flag"), [
    ({"epochs": 0}, "--epochs"), ({"imgsz": 16}, "--imgsz"), ({"batch": 0}, "--batch"),
    ({"patience": -1}, "--patience"), ({"nbs": 0}, "--nbs"), ({"lr0": 0.0}, "--lr0"),
    ({"hours": -1.0}, "--hours"), ({"cache": "gpu"}, "--cache"), ({"workers": -1}, "--workers"),
])  # fmt: skip
def test_bad_values_name_their_flag_before_ultralytics_is_imported(
        kw: dict[str, Any], flag: str, export: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ultralytics", None)  # an import would raise ExtraError, not ValueError
    with pytest.raises(ValueError, match=flag):
        train_seg(export, project=tmp_path / "runs", device="cpu", **kw)
    with pytest.raises(ValueError, match=flag):
        TrainSettings(**kw)
    with pytest.raises(ExtraError):  # the same call with good values does reach the import
        train_seg(export, project=tmp_path / "runs", device="cpu")


def test_cli_passes_the_options_and_refuses_bad_ones_in_one_line(export: Path, tmp_path: Path,
                                                                 seen: dict[str, Any],
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from obeyed_core import cli

    base = ["train", "seg", "--data", str(export), "--device", "cpu", "--project", str(tmp_path / "runs")]
    assert cli.main([*base, "--cache", "disk", "--patience", "7", "--lr0", "0.003", "--nbs", "32"]) == 0
    kw = seen["train"]
    assert (kw["cache"], kw["patience"], kw["lr0"], kw["nbs"]) == ("disk", 7, 0.003, 32)
    capsys.readouterr()
    assert cli.main([*base, "--name", "bad", "--patience", "-2"]) != 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("obeyed: error:")]
    assert len(lines) == 1 and "--patience" in lines[0] and "Traceback" not in err, err
