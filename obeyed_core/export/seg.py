"""Segmentation training data from recorded episodes: YOLO-seg or COCO, corrected masks where they exist.

One module because it holds one concept, the export: choosing each frame-view's masks, the train / val
split and the two label writers share the `_Image` records and the `ExportReport` they fill, and no other
module uses any of them apart.

For every exported frame and view: the saved correction (obeyed_core.annotate) if there is one, else the
recording's proposals, else (sim episodes) the ground truth grouped as the sim segmenter groups it. The
image is the recorded JPEG copied byte for byte (never re-encoded), written once.

Train / val are split by episode, so no episode has frames on both sides. The export is built in a
hidden folder next to `out` and renamed into place at the end: an interrupted export leaves no
half-written dataset behind.

YOLO-seg has neither holes nor multi-part instances. Holes are bridged into their outer contour (a
zero-width cut, see obeyed_core.masks); the parts of one instance are joined into one row the same way
(`yolo_parts="join"`, what ultralytics' own COCO converter does), or written as one row per part
(`yolo_parts="split"`). COCO keeps every mask exact as RLE (`coco_masks="rle"`), or as bridged polygons.
"""

from __future__ import annotations

import io
import json
import os
import random
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml
from mcap.exceptions import McapError
from PIL import Image
from tqdm import tqdm

from obeyed_core.annotate.store import (
    AnnotationStore,
    FrameStatus,
    Instance,
    recorded_frame,
    recorded_instances,
)
from obeyed_core.atomic import contained, write_bytes, write_json
from obeyed_core.masks import (
    join_parts,
    mask_to_polygons,
    rle_area,
    rle_bbox,
    rle_encode,
    to_normalized,
    yolo_row,
)
from obeyed_core.record import foxglove as fg
from obeyed_core.record.catalog import EpisodeSummary, list_episodes
from obeyed_core.record.reader import EpisodeFrame, EpisodeReader
from obeyed_core.types import PROPOSAL_CLASSES, VIEWS, View

Format = Literal["yolo", "coco"]
ClassMode = Literal["two", "names"]
SPLITS: tuple[str, str] = ("train", "val")
MANIFEST = "export.json"
_EXT = {"jpeg": "jpg", "png": "png", "webp": "webp"}


@dataclass
class SplitReport:
    episodes: list[str] = field(default_factory=list)
    images: int = 0
    instances: int = 0


@dataclass
class ExportReport:
    """What an export wrote; `to_json()` is what `obeyed export seg` prints as its last line."""

    out: Path
    fmt: Format
    classes: list[str]
    splits: dict[str, SplitReport]
    corrected_images: int = 0  # masks from a saved correction
    recorded_images: int = 0  # masks from the recording (proposals or sim ground truth)
    skipped_unreviewed: int = 0  # left out by reviewed_only
    skipped_subsampled: int = 0  # left out by every_n
    no_annotation: int = 0  # frames with neither a correction nor recorded masks
    empty_instances: int = 0  # instances without a pixel (not written)
    dropped_pixels: int = 0  # pixels of parts too thin to outline (YOLO / COCO polygons only)
    files: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)  # {"episode", "reason"}: damaged, foreign
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["out"] = str(self.out)
        return d

    def text(self) -> str:
        classes = ", ".join(self.classes)
        lines = [f"{self.fmt} export -> {self.out} ({self.seconds:.1f} s), classes: {classes}"]
        for name, s in self.splits.items():
            lines.append(f"  {name:<5} {len(s.episodes):>4} episodes {s.images:>7} images "
                         f"{s.instances:>8} instances")
        lines.append(f"  masks: {self.corrected_images} corrected, {self.recorded_images} recorded; "
                     f"skipped {self.skipped_unreviewed} unreviewed, {self.skipped_subsampled} subsampled, "
                     f"{self.no_annotation} without masks")
        lines += [f"  skipped {s['episode']}: {s['reason']}" for s in self.skipped]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


@dataclass
class _Image:
    split: str
    file_name: str
    width: int
    height: int
    episode: str
    frame: int
    view: View
    source: str
    objects: list[tuple[str, Instance]]  # (class name, instance)


def split_episodes(names: Sequence[str], val_fraction: float, seed: int = 0) -> dict[str, list[str]]:
    """Episodes -> train / val; deterministic for a seed; val gets >= 1 episode when there are >= 2."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    order = sorted(names)
    random.Random(seed).shuffle(order)
    n_val = round(len(order) * val_fraction)
    if val_fraction > 0 and len(order) >= 2:
        n_val = min(max(n_val, 1), len(order) - 1)
    return {"train": sorted(order[n_val:]), "val": sorted(order[:n_val])}


def export_seg(
    episodes_dir: str | Path,
    out: str | Path,
    fmt: Format = "yolo",
    val_fraction: float = 0.2,
    classes: ClassMode = "two",
    reviewed_only: bool = False,
    views: Sequence[View] = VIEWS,
    progress: bool = True,
    *,
    every_n: int = 1,
    seed: int = 0,
    coco_masks: Literal["rle", "polygons"] = "rle",
    yolo_parts: Literal["join", "split"] = "join",
    overwrite: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> ExportReport:
    """Export every episode of `episodes_dir` as a YOLO-seg or COCO dataset at `out`.

    Args:
        classes: "two" = the paper's robot_arm / object; "names" = robot_arm + one class per object name
            (an instance without a name falls back to its class).
        reviewed_only: only frames an operator accepted.
        every_n: keep every n-th frame, plus every frame with a human save (edited or accepted).
        overwrite: replace `out` when it holds an earlier export (never a folder that is not one).
        on_progress: called with (done, total) frame-views, e.g. for the annotation page's progress bar.
    """
    t0 = time.monotonic()
    views = _check_args(fmt, classes, every_n, views)
    out = contained(out, Path(out).parent)  # a linked export folder would be written where it points
    _check_target(out, overwrite)

    report = ExportReport(out=out, fmt=fmt, classes=[], splits={s: SplitReport() for s in SPLITS})
    by_name, split_of = _plan_splits(Path(episodes_dir), val_fraction, seed, report)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        opts = _ViewOptions(views, tmp, every_n, reviewed_only)
        images = _collect_images(by_name, split_of, opts, report, fmt, progress, on_progress)
        _write_labels(tmp, out, images, report, fmt, classes, coco_masks, yolo_parts)
        report.seconds = time.monotonic() - t0
        write_json(tmp / MANIFEST, report.to_json())
        report.files.append(MANIFEST)
        _move_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def _check_args(fmt: str, classes: str, every_n: int, views: Sequence[View]) -> tuple[View, ...]:
    """Reject bad options before anything is read or written; returns the views as a tuple."""
    if fmt not in ("yolo", "coco"):
        raise ValueError(f"format must be 'yolo' or 'coco', got {fmt!r}")
    if classes not in ("two", "names"):
        raise ValueError(f"classes must be 'two' or 'names', got {classes!r}")
    if every_n < 1:
        raise ValueError(f"every_n must be >= 1, got {every_n}")
    views = tuple(views)
    for v in views:
        if v not in VIEWS:
            raise ValueError(f"unknown view {v!r}; choose from {VIEWS}")
    return views


def _plan_splits(episodes_dir: Path, val_fraction: float, seed: int,
                 report: ExportReport) -> tuple[dict[str, EpisodeSummary], dict[str, str]]:
    """The readable episodes by name and the split each one goes to (train / val, by episode)."""
    rows = _readable_episodes(episodes_dir, report)
    if not rows:
        why = "; ".join(f"{s['episode']}: {s['reason']}" for s in report.skipped)
        raise ValueError(f"no readable episode in {episodes_dir}" + (f" ({why})" if why else ""))
    by_name = {s.name: s for s in rows}
    if len(by_name) != len(rows):
        raise ValueError("two episode files share a name (a .mcap and a recovered copy?): export them apart")
    splits = split_episodes(list(by_name), val_fraction, seed)
    split_of = {n: split for split, ns in splits.items() for n in ns}
    if val_fraction > 0 and not any(v == "val" for v in split_of.values()):
        report.warnings.append("only one episode: the val split is empty")
    return by_name, split_of


@dataclass(frozen=True)
class _ViewOptions:
    """What decides, for every frame-view, whether and where it is exported."""

    views: tuple[View, ...]
    tmp: Path
    every_n: int
    reviewed_only: bool


def _collect_images(by_name: dict[str, EpisodeSummary], split_of: dict[str, str], opts: _ViewOptions,
                    report: ExportReport, fmt: Format, progress: bool,
                    on_progress: Callable[[int, int], None] | None) -> list[_Image]:
    """Copy the image of every exported frame-view into `opts.tmp` and return them with their masks."""
    total = sum(s.frames for s in by_name.values()) * len(opts.views)
    done = 0
    images: list[_Image] = []
    bar_args = {"total": total, "desc": f"export {fmt}", "unit": "img", "disable": not progress}
    with tqdm(**bar_args, file=sys.stderr) as bar:

        def tick() -> None:
            nonlocal done
            done += 1
            bar.update(1)
            if on_progress is not None:
                on_progress(done, total)

        for name in sorted(by_name):
            split = split_of[name]
            report.splits[split].episodes.append(name)
            images += _export_episode(by_name[name].path, name, split, opts, report, tick)
    return images


def _export_episode(path: Path, name: str, split: str, opts: _ViewOptions, report: ExportReport,
                    tick: Callable[[], None]) -> list[_Image]:
    """Every frame-view of one episode; `tick` is called once per frame-view, exported or not."""
    images = []
    with EpisodeReader(path) as ep:
        store = AnnotationStore(ep.path)
        status = {v: store.frames(v) for v in opts.views}
        for i in range(len(ep)):
            recorded: EpisodeFrame | None = None
            for v in opts.views:
                img, recorded = _export_view(ep, store, status[v].get(i), name, i, v, split, opts.tmp,
                                             opts.every_n, opts.reviewed_only, recorded, report)
                if img is not None:
                    images.append(img)
                tick()
    return images


def _write_labels(tmp: Path, out: Path, images: list[_Image], report: ExportReport, fmt: Format,
                  classes: ClassMode, coco_masks: Literal["rle", "polygons"],
                  yolo_parts: Literal["join", "split"]) -> None:
    """The class list, the labels in `fmt`, and the image / instance counts per split."""
    report.classes = _class_names(images, classes)
    if fmt == "yolo":
        _write_yolo(tmp, out, images, report, classes, yolo_parts)
    else:
        _write_coco(tmp, images, report, classes, coco_masks)
    for img in images:
        s = report.splits[img.split]
        s.images += 1
        s.instances += len(img.objects)


def _readable_episodes(episodes_dir: Path, report: ExportReport) -> list[EpisodeSummary]:
    """The episodes to export. A damaged or foreign file is skipped and reported (in `report.skipped`
    and one stderr line each), never a reason to abort the others: every chunk is decompressed and
    CRC-checked first (a full read of the file, ~1 s per GB), so a flipped bit is found before any
    image of that episode is written."""
    rows = []
    for s in list_episodes(episodes_dir):
        reason = s.error if s.status == "corrupt" else ""
        if not reason and s.frames:
            try:
                with EpisodeReader(s.path) as ep:
                    reason = "; ".join(ep.verify_chunks())
            except (McapError, ValueError, OSError) as e:
                reason = str(e)
        if reason:
            report.skipped.append({"episode": s.name, "reason": f"unreadable: {reason}"})
            print(f"export seg: skipped {s.path.name}: unreadable: {reason}", file=sys.stderr)
        elif s.frames == 0:
            report.warnings.append(f"{s.path.name}: no complete frame, skipped")
        else:
            if s.status == "crashed":
                report.warnings.append(f"{s.path.name}: crashed recording, its complete frames exported")
            rows.append(s)
    return rows


def _check_target(out: Path, overwrite: bool) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not (out / MANIFEST).is_file():
            raise FileExistsError(f"{out} exists and is not an earlier export: choose an empty or new folder")
        if not overwrite:
            raise FileExistsError(f"{out} holds an earlier export; pass overwrite=True (--overwrite) to "
                                  "replace it")


def _move_into_place(tmp: Path, out: Path) -> None:
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _export_view(
    ep: EpisodeReader, store: AnnotationStore, st: FrameStatus | None, episode: str, i: int, view: View,
    split: str, tmp: Path, every_n: int, reviewed_only: bool, recorded: EpisodeFrame | None,
    report: ExportReport,
) -> tuple[_Image | None, EpisodeFrame | None]:
    """One frame-view: pick its masks, copy its image. `recorded` caches the decoded frame across views."""
    if reviewed_only and not (st and st.reviewed):
        report.skipped_unreviewed += 1
        return None, recorded
    human = st is not None and st.source != "propagated"
    if every_n > 1 and i % every_n and not human:
        report.skipped_subsampled += 1
        return None, recorded
    record = store.load(view, i) if st is not None else None
    if record is not None:
        instances, source, w, h = record.instances, "correction", record.width, record.height
    else:
        if recorded is None:
            recorded = recorded_frame(ep, i)
        instances, source = recorded_instances(recorded.view(view))
        if source == "none":
            report.no_annotation += 1
            return None, recorded
        w = h = 0
    msg = ep.step_message(f"/{view}/rgb", i)
    if msg is None:
        report.warnings.append(f"{episode} frame {i}: no {view} image, skipped")
        return None, recorded
    data = fg.unb64(msg["data"])
    with Image.open(io.BytesIO(data)) as im:
        iw, ih = im.size
    if source == "correction" and (iw, ih) != (w, h):
        raise ValueError(f"{episode} {view} frame {i}: correction is {w}x{h} but the image is {iw}x{ih}")
    file_name = f"{episode}__{view}__{i:06d}.{_EXT.get(str(msg.get('format', 'jpeg')), 'jpg')}"
    write_bytes(tmp / "images" / split / file_name, data)
    objects = []
    for inst in instances:
        if inst.mask.shape != (ih, iw):
            raise ValueError(f"{episode} {view} frame {i}: mask {inst.mask.shape} vs image {ih}x{iw}")
        if not inst.mask.any():
            report.empty_instances += 1
            continue
        objects.append((inst.name or inst.cls, inst))
    if source == "correction":
        report.corrected_images += 1
    else:
        report.recorded_images += 1
    return _Image(split, file_name, iw, ih, episode, i, view, source, objects), recorded


def _class_names(images: list[_Image], mode: ClassMode) -> list[str]:
    if mode == "two":
        return list(PROPOSAL_CLASSES)
    names = {n for img in images for n, _ in img.objects}
    return (["robot_arm"] if "robot_arm" in names else []) + sorted(names - {"robot_arm"})


def _class_of(name: str, inst: Instance, classes: list[str], mode: ClassMode) -> int:
    return classes.index(inst.cls if mode == "two" else name)


def _write_yolo(tmp: Path, out: Path, images: list[_Image], report: ExportReport, mode: ClassMode,
                parts_mode: Literal["join", "split"]) -> None:
    for split in SPLITS:
        (tmp / "images" / split).mkdir(parents=True, exist_ok=True)
        (tmp / "labels" / split).mkdir(parents=True, exist_ok=True)
    for img in images:
        lines = []
        for name, inst in img.objects:
            polys = mask_to_polygons(inst.mask)
            report.dropped_pixels += polys.dropped_pixels
            if not polys.parts:
                continue
            parts = [join_parts(polys.parts)] if parts_mode == "join" else polys.parts
            cid = _class_of(name, inst, report.classes, mode)
            lines += [yolo_row(cid, to_normalized(p, img.width, img.height)) for p in parts]
        label = tmp / "labels" / img.split / (Path(img.file_name).stem + ".txt")
        write_bytes(label, ("\n".join(lines) + "\n" if lines else "").encode())
    data = {"path": str(out), "train": "images/train", "val": "images/val",
            "names": dict(enumerate(report.classes))}
    write_bytes(tmp / "data.yaml", yaml.safe_dump(data, sort_keys=False).encode())
    report.files += ["data.yaml", "images/train", "images/val", "labels/train", "labels/val"]


def _write_coco(tmp: Path, images: list[_Image], report: ExportReport, mode: ClassMode,
                coco_masks: Literal["rle", "polygons"]) -> None:
    categories = [{"id": k + 1, "name": n, "supercategory": "robot_arm" if n == "robot_arm" else "object"}
                  for k, n in enumerate(report.classes)]
    for split in SPLITS:
        (tmp / "images" / split).mkdir(parents=True, exist_ok=True)
        doc: dict[str, Any] = {
            "info": {"description": "OBEYED Studio segmentation export", "version": "1.0",
                     "date_created": time.strftime("%Y-%m-%d %H:%M:%S")},
            "licenses": [], "images": [], "annotations": [], "categories": categories,
        }  # fmt: skip
        ann_id = 1
        for img in (im for im in images if im.split == split):
            image_id = len(doc["images"]) + 1
            doc["images"].append({"id": image_id, "file_name": img.file_name, "width": img.width,
                                  "height": img.height, "episode": img.episode, "frame": img.frame,
                                  "view": img.view, "mask_source": img.source})
            for name, inst in img.objects:
                rle = rle_encode(inst.mask)
                seg: Any = rle
                if coco_masks == "polygons":
                    polys = mask_to_polygons(inst.mask)
                    report.dropped_pixels += polys.dropped_pixels
                    if not polys.parts:
                        continue
                    seg = [(p + 0.5).ravel().tolist() for p in polys.parts]  # pixel centres, as detectron2
                category = _class_of(name, inst, report.classes, mode) + 1
                doc["annotations"].append({
                    "id": ann_id, "image_id": image_id, "category_id": category,
                    "segmentation": seg, "area": rle_area(rle), "bbox": rle_bbox(rle), "iscrowd": 0,
                    "instance_id": int(inst.id), "object_name": inst.name,
                })  # fmt: skip
                ann_id += 1
        rel = f"annotations/instances_{split}.json"
        write_bytes(tmp / rel, _json_bytes(doc))
        report.files.append(rel)
    report.files += ["images/train", "images/val"]


def _json_bytes(doc: dict[str, Any]) -> bytes:
    return json.dumps(doc, separators=(",", ":")).encode()

