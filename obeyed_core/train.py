"""`obeyed train seg`: fine-tune YOLO11-seg on an `export_seg` dataset with ultralytics, offline.

ultralytics (AGPL-3.0) is the optional `yolo` extra and is imported only inside `train_seg`.

Defaults follow the paper's appendix "YOLO11-Seg Training Details" (Table: 960 px, batch 16, AdamW,
5 epochs; augmentation: MixUp 0.15, Copy-Paste 0.30, horizontal flip 0.5, rotation +-3 deg, scale +-15 %,
shear 0.5). The paper starts from the pretrained `yolo11l-seg` checkpoint; nothing can be downloaded
here, so the default is the random-init `yolo11n-seg.yaml` (REFERENCE.md §12): pass a local
`yolo11l-seg.pt` as `model` to follow the paper exactly.

Offline (REFERENCE.md §12): YOLO_OFFLINE=1, YOLO_AUTOINSTALL=0, YOLO_CONFIG_DIR pointing at a folder that
holds a font as Ultralytics/Arial.ttf (matplotlib's DejaVuSans.ttf; otherwise every train/val run asks
the network for Arial.ttf), and the settings' `sync` off.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

#: The paper's augmentation (appendix), in ultralytics' argument names.
PAPER_AUGMENTATION: dict[str, float] = {
    "mixup": 0.15, "copy_paste": 0.30, "fliplr": 0.5, "degrees": 3.0, "scale": 0.15, "shear": 0.5,
}  # fmt: skip
FONT_NAME = "Arial.ttf"
YOLO_EXTRA_HINT = ("pip install 'obeyed-studio[yolo]'  (ultralytics; it needs torchvision, "
                   "see REFERENCE.md §12)")


class MissingExtraError(ImportError):
    """ultralytics is not installed."""


@dataclass
class TrainResult:
    save_dir: Path
    best: Path | None
    last: Path | None
    metrics: dict[str, float] = field(default_factory=dict)
    args: dict[str, Any] = field(default_factory=dict)


def _font_source() -> Path | None:
    try:
        import matplotlib

        p = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
        if p.is_file():
            return p
    except ImportError:
        pass
    for cand in (Path("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"),):
        if cand.is_file():
            return cand
    return None


def configure_offline(config_dir: str | Path) -> Path:
    """Environment for an ultralytics that never touches the network; call before importing it.

    ultralytics versions differ on whether YOLO_CONFIG_DIR is the settings folder itself or its parent
    (newer ones append "Ultralytics"), so the font goes to both.
    """
    config_dir = Path(config_dir).resolve()
    for d in (config_dir, config_dir / "Ultralytics"):
        d.mkdir(parents=True, exist_ok=True)
        font = d / FONT_NAME
        src = _font_source()
        if not font.exists() and src is not None:
            shutil.copyfile(src, font)
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_AUTOINSTALL"] = "0"
    os.environ["YOLO_CONFIG_DIR"] = str(config_dir)
    return config_dir


def _import_ultralytics() -> Any:
    try:
        import ultralytics
    except ImportError as e:
        raise MissingExtraError(
            "`obeyed train seg` needs ultralytics, the optional `yolo` extra, which is not installed: "
            + YOLO_EXTRA_HINT
        ) from e
    with_settings = getattr(ultralytics, "settings", None)
    if with_settings is not None:
        with_settings.update({"sync": False})
    return ultralytics


def check_dataset(data_yaml: str | Path) -> dict[str, Any]:
    """The data.yaml of an export, checked before any heavy import: path, train, val, names, folders."""
    path = Path(data_yaml)
    if path.is_dir():
        path = path / "data.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no data.yaml (make one with `obeyed export seg --format yolo`)")
    data = yaml.safe_load(path.read_text()) or {}
    missing = [k for k in ("path", "train", "val", "names") if k not in data]
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)}")
    root = Path(data["path"])
    if not root.is_absolute():
        root = (path.parent / root).resolve()
    for split in ("train", "val"):
        if not (root / data[split]).is_dir():
            raise FileNotFoundError(f"{path}: the {split} images folder {root / data[split]} does not exist")
    if not any((root / data["train"]).iterdir()):
        raise ValueError(f"{path}: the train split has no images")
    if not any((root / data["val"]).iterdir()):
        raise ValueError(f"{path}: the val split has no images "
                         "(export with --val-fraction > 0 and >= 2 episodes)")
    return {**data, "yaml": path.resolve()}


def train_seg(
    data_yaml: str | Path,
    *,
    model: str = "yolo11n-seg.yaml",
    epochs: int = 5,
    imgsz: int = 960,
    batch: int = 16,
    optimizer: str = "AdamW",
    device: str = "cpu",
    project: str | Path = "runs/seg",
    name: str = "train",
    workers: int = 0,
    augment: Mapping[str, float] | None = None,
    config_dir: str | Path | None = None,
    extra: Mapping[str, Any] | None = None,
) -> TrainResult:
    """Train a YOLO11-seg model on `data_yaml` (or the export folder holding it).

    Args:
        model: a model yaml (random init, no download) or a local .pt checkpoint (the paper: yolo11l-seg.pt).
        augment: ultralytics augmentation arguments; default the paper's (PAPER_AUGMENTATION).
        config_dir: where ultralytics keeps settings and the font; default `<project>/.ultralytics`.
        extra: any other ultralytics train argument (e.g. {"amp": False, "plots": False, "patience": 0}).
    """
    data = check_dataset(data_yaml)
    project = Path(project).resolve()
    if model.endswith(".pt") and not Path(model).is_file():
        raise FileNotFoundError(f"{model}: no such checkpoint (weights cannot be downloaded here; pass a "
                                "local file or a model yaml such as yolo11n-seg.yaml)")
    configure_offline(config_dir if config_dir is not None else project / ".ultralytics")
    ul = _import_ultralytics()
    args: dict[str, Any] = {
        "data": str(data["yaml"]), "epochs": int(epochs), "imgsz": int(imgsz), "batch": int(batch),
        "optimizer": optimizer, "device": device, "project": str(project), "name": name,
        "workers": int(workers),
        "exist_ok": False, **dict(PAPER_AUGMENTATION if augment is None else augment), **dict(extra or {}),
    }  # fmt: skip
    yolo = ul.YOLO(model, task="segment")
    results = yolo.train(**args)
    trainer = getattr(yolo, "trainer", None)
    save_dir = Path(getattr(trainer, "save_dir", project / name))
    best, last = save_dir / "weights" / "best.pt", save_dir / "weights" / "last.pt"
    metrics = {}
    for k, v in (getattr(results, "results_dict", None) or {}).items():
        try:
            metrics[str(k)] = float(v)
        except (TypeError, ValueError):
            continue
    return TrainResult(save_dir, best if best.is_file() else None, last if last.is_file() else None, metrics,
                       args)
