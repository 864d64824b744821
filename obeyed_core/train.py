"""`obeyed train seg`: train YOLO11-seg on an `export_seg` dataset with ultralytics, offline.

ultralytics (AGPL-3.0) is the optional `yolo` extra and is imported only inside `train_seg`.

Two presets. With a GPU: the paper's appendix "YOLO11-Seg Training Details" (YOLO11l-seg, 960 px, batch 16,
AdamW, 5 epochs). Without one: YOLO11n-seg at 416 px, batch 8, 2 loader workers, 30 epochs, which a 2-core
CPU trains in minutes per epoch on a few hundred images; there the images are cached in RAM and every batch
is an optimizer step (nominal batch = batch, AdamW lr0 0.002). ultralytics' own nominal batch of 64 would
accumulate 8 batches of 8 per step: ~5 steps per epoch on 300 images, too few for a model trained from
random init in tens of epochs; lr0 0.002 is the AdamW rate ultralytics itself picks for short runs (its 0.01
default is meant for SGD). Both use the paper's augmentation (MixUp 0.15,
Copy-Paste 0.30, horizontal flip 0.5, rotation +-3 deg, scale +-15 %, shear 0.5). The paper starts from the
pretrained `yolo11l-seg.pt`; nothing can be downloaded here, so the presets start from the architecture
file (random init): pass a local checkpoint as `model` to fine-tune it instead.

Offline: YOLO_OFFLINE=1, YOLO_AUTOINSTALL=0, YOLO_CONFIG_DIR pointing at a folder that holds a font as
Ultralytics/Arial.ttf (matplotlib's DejaVuSans.ttf; otherwise every train/val run asks the network for
Arial.ttf), and the settings' `sync` off.

Beside `best.pt` goes a model card (`model_card.json` + `model_card.md`): data, classes, epochs, image size,
device, mask mAP50 / mAP50-95, training time and versions.
"""

from __future__ import annotations

import csv
import logging
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

from obeyed_core import atomic
from obeyed_core.extras import ExtraError, configure_offline, import_extra, import_ultralytics

#: The paper's augmentation (appendix), in ultralytics' argument names.
PAPER_AUGMENTATION: dict[str, float] = {
    "mixup": 0.15, "copy_paste": 0.30, "fliplr": 0.5, "degrees": 3.0, "scale": 0.15, "shear": 0.5,
}  # fmt: skip
MissingExtraError = ExtraError  # the name callers used before the extras module


#: ultralytics' `cache` values by our name: images decoded once and kept in RAM / as .npy files, or read each time.
CACHE_MODES: dict[str, str | bool] = {"ram": "ram", "disk": "disk", "none": False}


@dataclass(frozen=True)
class TrainPreset:
    """Defaults of `train_seg` for one kind of device. `nbs` None: the batch size (no gradient accumulation)."""

    model: str
    imgsz: int
    batch: int
    workers: int
    epochs: int
    optimizer: str = "AdamW"
    lr0: float = 0.01  # ultralytics' default
    nbs: int | None = 64  # ultralytics' default nominal batch size
    cache: str = "none"
    patience: int = 100  # ultralytics' default: epochs without a better val fitness before it stops


#: The paper's settings, for a GPU.
GPU_PRESET = TrainPreset("yolo11l-seg.yaml", imgsz=960, batch=16, workers=8, epochs=5)
#: What a 2-core CPU machine trains in reasonable time.
CPU_PRESET = TrainPreset("yolo11n-seg.yaml", imgsz=416, batch=8, workers=2, epochs=30, lr0=0.002, nbs=None,
                         cache="ram")


@dataclass
class TrainResult:
    save_dir: Path
    best: Path | None
    last: Path | None
    metrics: dict[str, float] = field(default_factory=dict)
    args: dict[str, Any] = field(default_factory=dict)
    card: Path | None = None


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


def resolve_device(device: str) -> str:
    """"auto" -> "0" (the first GPU) when torch sees one, else "cpu"; anything else unchanged."""
    if device != "auto":
        return device
    torch = import_extra("torch", extra="yolo", what="`obeyed train seg`")
    return "0" if torch.cuda.is_available() else "cpu"


def preset_for(device: str) -> TrainPreset:
    return CPU_PRESET if device == "cpu" else GPU_PRESET


@contextmanager
def progress_on_stderr() -> Iterator[None]:
    """ultralytics logs and draws its bars on stdout; send both to stderr so stdout ends in our JSON."""
    handlers = [h for h in logging.getLogger("ultralytics").handlers
                if isinstance(h, logging.StreamHandler) and h.stream not in (sys.stderr, sys.__stderr__)]
    streams = [h.setStream(sys.stderr) for h in handlers]
    try:
        with redirect_stdout(sys.stderr):
            yield
    finally:
        for h, stream in zip(handlers, streams, strict=True):
            h.setStream(stream)


def _run_dir(project: Path, name: str, resume: bool) -> tuple[Path, Path | None]:
    """The run folder and, when resuming, its last.pt; refuse to mix a new run into an old one."""
    save_dir = project / name
    last = save_dir / "weights" / "last.pt"
    if resume:
        if not last.is_file():
            raise FileNotFoundError(f"{last}: nothing to resume (start the run without --resume)")
        return save_dir, last
    if any((save_dir / "weights").glob("*.pt")):
        raise FileExistsError(f"{save_dir} holds an earlier run: pass --resume to continue it, or another "
                              "--name / --project for a new one")
    return save_dir, None


@dataclass(frozen=True)
class TrainSettings:
    """What the caller chose; None takes the device's preset. Checked here, before anything is imported."""

    epochs: int | None = None
    imgsz: int | None = None
    batch: int | None = None
    workers: int | None = None
    optimizer: str | None = None
    hours: float | None = None
    cache: str | None = None
    patience: int | None = None
    lr0: float | None = None
    nbs: int | None = None

    def __post_init__(self) -> None:
        for key, low in (("epochs", 1), ("imgsz", 32), ("batch", 1), ("workers", 0), ("patience", 0), ("nbs", 1)):
            v = getattr(self, key)
            if v is not None and (not isinstance(v, int) or v < low):
                raise ValueError(f"{key} {v!r}: must be an integer >= {low} (--{key.replace('_', '-')})")
        for key in ("hours", "lr0"):
            v = getattr(self, key)
            if v is not None and not v > 0:
                raise ValueError(f"{key} {v!r}: must be > 0 (--{key})")
        if self.cache is not None and self.cache not in CACHE_MODES:
            raise ValueError(f"cache {self.cache!r}: choose one of {', '.join(CACHE_MODES)} (--cache)")

    def ultralytics_args(self, preset: TrainPreset) -> dict[str, Any]:
        """ultralytics train arguments: these settings over `preset`."""

        def pick(key: str) -> Any:
            v = getattr(self, key)
            return getattr(preset, key) if v is None else v

        batch = int(pick("batch"))
        nbs = self.nbs if self.nbs is not None else (preset.nbs or batch)
        return {
            "epochs": int(pick("epochs")), "imgsz": int(pick("imgsz")), "batch": batch,
            "workers": int(pick("workers")), "optimizer": str(pick("optimizer")), "lr0": float(pick("lr0")),
            "nbs": int(nbs), "cache": CACHE_MODES[str(pick("cache"))], "patience": int(pick("patience")),
            **({"time": float(self.hours)} if self.hours else {}),
        }  # fmt: skip


def train_seg(
    data_yaml: str | Path,
    *,
    model: str | None = None,
    epochs: int | None = None,
    imgsz: int | None = None,
    batch: int | None = None,
    workers: int | None = None,
    optimizer: str | None = None,
    device: str = "auto",
    project: str | Path = "runs/seg",
    name: str = "train",
    resume: bool = False,
    hours: float | None = None,
    cache: str | None = None,
    patience: int | None = None,
    lr0: float | None = None,
    nbs: int | None = None,
    augment: Mapping[str, float] | None = None,
    config_dir: str | Path | None = None,
    extra: Mapping[str, Any] | None = None,
    callbacks: Mapping[str, Callable[[Any], None]] | None = None,
) -> TrainResult:
    """Train a YOLO11-seg model on `data_yaml` (or the export folder holding it) into `project/name`.

    Arguments left None come from the device's preset (GPU_PRESET: the paper's; CPU_PRESET otherwise).
    Args:
        model: a model yaml (random init, no download) or a local .pt checkpoint to fine-tune.
        hours: a time budget; ultralytics then fits the epoch count to it (overrides `epochs`).
        cache: "ram", "disk" or "none" (see CACHE_MODES).
        patience: stop after this many epochs without a better val fitness (0: never stop early).
        lr0, nbs: initial learning rate; nominal batch size that gradients are accumulated to.
        resume: continue the interrupted run in `project/name` from its last.pt (ultralytics' resume).
        augment: ultralytics augmentation arguments; default the paper's (PAPER_AUGMENTATION).
        config_dir: where ultralytics keeps settings and the font; default `<project>/.ultralytics`.
        extra: any other ultralytics train argument (e.g. {"amp": False, "plots": False, "patience": 0}).
        callbacks: ultralytics callbacks by event name (e.g. "on_fit_epoch_end").
    """
    settings = TrainSettings(epochs=epochs, imgsz=imgsz, batch=batch, workers=workers, optimizer=optimizer,
                             hours=hours, cache=cache, patience=patience, lr0=lr0, nbs=nbs)
    data = check_dataset(data_yaml)
    project = Path(project).resolve()
    save_dir, last = _run_dir(project, name, resume)
    if model is not None and model.endswith(".pt") and not Path(model).is_file():
        raise FileNotFoundError(f"{model}: no such checkpoint (weights cannot be downloaded here; pass a "
                                "local file or a model yaml such as yolo11n-seg.yaml)")
    configure_offline(config_dir if config_dir is not None else project / ".ultralytics")
    ul = import_ultralytics("`obeyed train seg`")
    device = resolve_device(device)
    preset = preset_for(device)
    args: dict[str, Any] = {
        "data": str(data["yaml"]), **settings.ultralytics_args(preset), "device": device,
        "project": str(project), "name": name, "exist_ok": True,
        **dict(PAPER_AUGMENTATION if augment is None else augment), **dict(extra or {}),
    }  # fmt: skip
    source = str(last) if last is not None else (model or preset.model)
    yolo, results, wall = _fit(ul, source, args, device, resume=last is not None, callbacks=callbacks)
    return _train_result(yolo, results, save_dir, args, data, source=source, resumed=last is not None,
                         wall_s=wall)


def _fit(ul: Any, source: str, args: dict[str, Any], device: str, *, resume: bool,
         callbacks: Mapping[str, Callable[[Any], None]] | None) -> tuple[Any, Any, float]:
    """Build the YOLO model from `source` and train it: (model, ultralytics' results, wall seconds). A resumed
    run is given only what may differ on this machine (data path, device, loader workers): the rest is the
    checkpoint's."""
    yolo = ul.YOLO(source, task="segment")
    for event, fn in (callbacks or {}).items():
        yolo.add_callback(event, fn)
    started = time.monotonic()
    with progress_on_stderr():
        if resume:
            results = yolo.train(resume=True, data=args["data"], device=device, workers=args["workers"])
        else:
            results = yolo.train(**args)
    return yolo, results, time.monotonic() - started


def _train_result(yolo: Any, results: Any, save_dir: Path, args: dict[str, Any], data: dict[str, Any], *,
                  source: str, resumed: bool, wall_s: float) -> TrainResult:
    """The run's weights, metrics and settings, with a model card beside best.pt when there is one. The
    trainer's own save folder and arguments win over ours: on resume the checkpoint's settings rule."""
    trainer = getattr(yolo, "trainer", None)
    save_dir = Path(getattr(trainer, "save_dir", save_dir))
    best, last_pt = save_dir / "weights" / "best.pt", save_dir / "weights" / "last.pt"
    metrics = _float_metrics(getattr(results, "results_dict", None) or {})
    targs = getattr(trainer, "args", None)
    if targs is not None:
        args.update({k: getattr(targs, k) for k in MODEL_CARD_KEYS if hasattr(targs, k)})
    res = TrainResult(save_dir, best if best.is_file() else None, last_pt if last_pt.is_file() else None,
                      metrics, args)
    if res.best is not None:
        res.card = write_model_card(res, data, source=source, resumed=resumed, wall_s=wall_s)
    return res


def _float_metrics(raw: Mapping[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in raw.items():
        try:
            out[str(k)] = float(v)
        except (TypeError, ValueError):
            continue
    return out


def read_results_csv(save_dir: Path) -> list[dict[str, float]]:
    """ultralytics' per-epoch results.csv as rows of floats (keys stripped); [] when absent."""
    path = Path(save_dir) / "results.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k.strip(): float(v) for k, v in r.items() if k and v not in (None, "")} for r in rows]


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for dist in ("obeyed-studio", "ultralytics", "torch", "torchvision"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


MODEL_CARD_KEYS = ("model", "epochs", "imgsz", "batch", "optimizer", "lr0", "nbs", "cache", "patience", "device",
                   "workers")


def model_card(res: TrainResult, data: Mapping[str, Any], *, source: str, resumed: bool,
               wall_s: float) -> dict[str, Any]:
    """What a user needs to know about `best.pt`: its data, classes, settings, final metrics, time, versions."""
    rows = read_results_csv(res.save_dir)
    final = rows[-1] if rows else {}
    train_time = final.get("time", wall_s)  # ultralytics' cumulative seconds, across a resume too
    names = data["names"]
    return {
        "weights": str(res.best), "data": str(data["yaml"]),
        "classes": {int(k): str(v) for k, v in (names.items() if isinstance(names, dict) else enumerate(names))},
        "started_from": source, "resumed": resumed,
        **{k: res.args.get(k) for k in MODEL_CARD_KEYS},
        "epochs_completed": len(rows),
        "metrics": {"mask_mAP50": res.metrics.get("metrics/mAP50(M)"),
                    "mask_mAP50_95": res.metrics.get("metrics/mAP50-95(M)"),
                    "box_mAP50": res.metrics.get("metrics/mAP50(B)"),
                    "box_mAP50_95": res.metrics.get("metrics/mAP50-95(B)")},
        "training_time_s": round(float(train_time), 1),
        "written": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": _versions(),
    }  # fmt: skip


def model_card_markdown(card: Mapping[str, Any]) -> str:
    m = card["metrics"]

    def f(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.3f}"

    classes = ", ".join(f"{k}: {v}" for k, v in card["classes"].items())
    versions = ", ".join(f"{k} {v}" for k, v in card["versions"].items())
    return "\n".join([
        f"# Model card: {Path(card['weights']).name}", "",
        f"- data: `{card['data']}`", f"- classes: {classes}",
        f"- started from: `{card['started_from']}`{' (resumed)' if card['resumed'] else ''}",
        f"- epochs: {card['epochs_completed']} of {card['epochs']}, image size {card['imgsz']}, "
        f"batch {card['batch']}, {card['optimizer']}, device {card['device']}",
        f"- mask mAP50 {f(m['mask_mAP50'])}, mask mAP50-95 {f(m['mask_mAP50_95'])} "
        f"(box {f(m['box_mAP50'])} / {f(m['box_mAP50_95'])}) on the export's val split",
        f"- training time: {card['training_time_s']:.0f} s", f"- versions: {versions}",
        f"- written {card['written']}", "",
    ])  # fmt: skip


def write_model_card(res: TrainResult, data: Mapping[str, Any], *, source: str, resumed: bool,
                     wall_s: float) -> Path:
    """model_card.json + model_card.md beside best.pt, each written atomically; returns the JSON path."""
    card = model_card(res, data, source=source, resumed=resumed, wall_s=wall_s)
    folder = Path(str(res.best)).parent
    atomic.write_bytes(folder / "model_card.md", model_card_markdown(card).encode())
    return atomic.write_json(folder / "model_card.json", card)
