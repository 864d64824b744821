"""Mask corrections, stored beside the episode; the MCAP itself is never written to.

Layout, for an episode `ep.mcap` (view = base | wrist):

    ep.annotations/
      .lock                                  flock'd while a save checks and writes (tabs, processes)
      <view>/000012.json                     the frame's current record (its latest revision)
      <view>/revisions/000012.r0003.json     every revision's record, the current one included
      <view>/revisions/000012.r0003.l0.png   its masks: uint16 label layers (pixel value i + 1 = instance i)

A save writes the new revision's PNGs and record under `revisions/` first, then replaces the current
record with os.replace: a crash at any point leaves the previous revision current and complete. Older
revisions are never deleted, so a refused or overwritten edit can always be read back. Each frame has a
revision number (0 = nothing saved, the recording is the annotation); a save names the revision it was
made from, and one made from a stale revision raises `ConflictError` (the API answers 409).

A record that only flips the reviewed flag points at the label PNGs of the revision it came from.

Why one module of ~400 lines: it is the one place that reads and writes this layout (the lock, the records,
their PNGs), and it reads the recording's own proposals too, since they are a frame's revision 0: an unsaved
and a saved frame come out as the same record.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from obeyed_core.atomic import contained, write_bytes, write_json
from obeyed_core.record import foxglove as fg
from obeyed_core.types import PROPOSAL_CLASSES, VIEWS, CameraFrame, ProposalClass, Proposals, SegInfo, View

if TYPE_CHECKING:
    from obeyed_core.record.reader import EpisodeFrame, EpisodeReader, RecordedView

FORMAT = "obeyed-annotation/1"
ANNOTATIONS_SUFFIX = ".annotations"
_FRAME_JSON = re.compile(r"^(\d{6})\.json$")
_locks_guard = threading.Lock()
_episode_locks: dict[str, threading.Lock] = {}  # one per annotations folder: episodes never wait on each other


def _episode_lock(root: Path) -> threading.Lock:
    key = str(Path(root).resolve())
    with _locks_guard:
        return _episode_locks.setdefault(key, threading.Lock())


class ConflictError(RuntimeError):
    """A save was made from a revision that is no longer the frame's current one."""

    def __init__(self, view: View, frame: int, base_revision: int, current_revision: int) -> None:
        super().__init__(
            f"{view} frame {frame} is at revision {current_revision}, but this edit was made from revision "
            f"{base_revision}: it was saved elsewhere in the meantime"
        )
        self.view, self.frame = view, frame
        self.base_revision, self.current_revision = base_revision, current_revision


@dataclass
class Instance:
    """One annotated instance: `cls` is the training class, `name` the object name (may be empty)."""

    id: int
    cls: ProposalClass
    name: str
    mask: np.ndarray  # H x W bool

    def __post_init__(self) -> None:
        if self.cls not in PROPOSAL_CLASSES:
            raise ValueError(f"instance {self.id}: class {self.cls!r} is not one of {PROPOSAL_CLASSES}")
        self.mask = np.asarray(self.mask, dtype=bool)
        if self.mask.ndim != 2:
            raise ValueError(f"instance {self.id}: mask must be H x W, got shape {self.mask.shape}")


@dataclass
class FrameStatus:
    """What the timeline needs about one frame: no masks decoded."""

    revision: int
    reviewed: bool
    source: str  # "edit" | "accept" | "propagated" | ...
    saved_at: float


@dataclass
class FrameRecord:
    """One revision of one frame's annotation."""

    view: View
    frame: int
    revision: int
    reviewed: bool
    source: str
    width: int
    height: int
    instances: list[Instance]
    saved_at: float = 0.0
    base_revision: int = 0
    extra: dict[str, Any] = field(default_factory=dict)  # e.g. {"propagated_from": 12, "methods": {...}}

    @property
    def status(self) -> FrameStatus:
        return FrameStatus(self.revision, self.reviewed, self.source, self.saved_at)


def annotations_dir(episode_path: str | Path) -> Path:
    """`<dir>/<name>.annotations` for `<dir>/<name>.mcap` (or a crashed `<name>.mcap.part`)."""
    p = Path(episode_path)
    name = p.name
    for suffix in (".part", ".mcap"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    return p.with_name(name + ANNOTATIONS_SUFFIX)


def instances_from_proposals(proposals: Proposals) -> list[Instance]:
    """Recorded proposals as editable instances; instance id = the proposal's mark number."""
    return [
        Instance(i + 1, proposals.classes[i], proposals.labels[i] or "", proposals.masks[i])
        for i in range(len(proposals))
    ]


class AnnotationStore:
    """The corrections of one episode (all views and frames). Safe across threads and processes."""

    def __init__(self, episode_path: str | Path) -> None:
        self.episode_path = Path(episode_path)
        self.root = annotations_dir(self.episode_path)

    # --- paths ----------------------------------------------------------------------------------------
    def _view_dir(self, view: View) -> Path:
        """The view's folder; OutsideFolderError when a link on the way leads out of the episode's folder
        (a `.annotations` or view link elsewhere would make saves write there)."""
        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r}; choose from {VIEWS}")
        folder = self.episode_path.parent
        contained(self.root, folder)
        contained(self.root / view / "revisions", folder)
        return self.root / view

    def _current_path(self, view: View, frame: int) -> Path:
        return self._view_dir(view) / f"{_frame(frame):06d}.json"

    def _revision_path(self, view: View, frame: int, revision: int) -> Path:
        return self._view_dir(view) / "revisions" / f"{_frame(frame):06d}.r{revision:04d}.json"

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        """One writer per episode at a time: this episode's thread lock (flock is per open file) plus
        flock (other processes). Saves on other episodes take other locks and never wait for this one."""
        contained(self.root, self.episode_path.parent)
        self.root.mkdir(parents=True, exist_ok=True)
        with _episode_lock(self.root), open(self.root / ".lock", "a+b") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    # --- reading --------------------------------------------------------------------------------------
    def _read_json(self, path: Path) -> dict[str, Any] | None:
        try:
            return dict(json.loads(path.read_text()))
        except FileNotFoundError:
            return None

    def revision(self, view: View, frame: int) -> int:
        """The frame's current revision; 0 when nothing was saved (the recording is the annotation)."""
        doc = self._read_json(self._current_path(view, frame))
        return int(doc["revision"]) if doc else 0

    def load(self, view: View, frame: int) -> FrameRecord | None:
        """The current record, masks decoded; None when nothing was saved for this frame."""
        doc = self._read_json(self._current_path(view, frame))
        return None if doc is None else self._decode(view, doc)

    def load_revision(self, view: View, frame: int, revision: int) -> FrameRecord:
        doc = self._read_json(self._revision_path(view, frame, revision))
        if doc is None or int(doc["revision"]) > self.revision(view, frame):
            raise FileNotFoundError(f"{view} frame {frame} has no revision {revision}")
        return self._decode(view, doc)

    def history(self, view: View, frame: int) -> list[FrameStatus]:
        """Every revision of the frame, oldest first (a revision written by a save that crashed before
        its commit is not listed)."""
        current = self.revision(view, frame)
        out = []
        for rev in range(1, current + 1):
            doc = self._read_json(self._revision_path(view, frame, rev))
            if doc is not None:
                out.append(_status(doc))
        return out

    def frames(self, view: View) -> dict[int, FrameStatus]:
        """frame -> status of every frame with a saved record in `view` (reads the small JSONs only)."""
        d = self._view_dir(view)
        out: dict[int, FrameStatus] = {}
        if not d.is_dir():
            return out
        for p in d.iterdir():
            m = _FRAME_JSON.match(p.name)
            if m is None:
                continue
            doc = self._read_json(p)
            if doc is not None:
                out[int(m.group(1))] = _status(doc)
        return dict(sorted(out.items()))

    def _decode(self, view: View, doc: dict[str, Any]) -> FrameRecord:
        if doc.get("format") != FORMAT:
            raise ValueError(f"{self.root}: unknown annotation format {doc.get('format')!r}")
        w, h = int(doc["width"]), int(doc["height"])
        items = doc["instances"]
        layers = [(self._view_dir(view) / rel).read_bytes() for rel in doc["layers"]]
        masks = fg.decode_label_layers(layers, len(items), h, w) if items else np.zeros((0, h, w), bool)
        instances = [Instance(int(it["id"]), it["class"], str(it.get("name", "")), masks[k])
                     for k, it in enumerate(items)]
        return self._record(view, doc, instances)

    def _record(self, view: View, doc: dict[str, Any], instances: list[Instance]) -> FrameRecord:
        w, h = int(doc["width"]), int(doc["height"])
        return FrameRecord(
            view=view, frame=int(doc["frame"]), revision=int(doc["revision"]), reviewed=bool(doc["reviewed"]),
            source=str(doc["source"]), width=w, height=h, instances=instances,
            saved_at=float(doc.get("saved_at", 0.0)), base_revision=int(doc.get("base_revision", 0)),
            extra=dict(doc.get("extra", {})),
        )  # fmt: skip

    # --- writing --------------------------------------------------------------------------------------
    def save(
        self,
        view: View,
        frame: int,
        instances: list[Instance],
        *,
        base_revision: int,
        width: int,
        height: int,
        reviewed: bool | None = None,
        source: str = "edit",
        extra: dict[str, Any] | None = None,
    ) -> FrameRecord:
        """Write a new revision made from `base_revision` and return it, as written (the caller answers
        with this record, never with a re-read that another save may have replaced meanwhile);
        ConflictError if `base_revision` is no longer current.

        The masks are PNG-encoded once, before the lock is taken: the lock covers only the revision check
        and the writes. `reviewed=None` keeps the current flag (an edit of an accepted frame stays
        accepted until the operator says otherwise).
        """
        ids = [inst.id for inst in instances]
        if len(set(ids)) != len(ids):
            raise ValueError(f"instance ids must be unique within a frame, got {ids}")
        for inst in instances:
            if inst.mask.shape != (height, width):
                raise ValueError(f"instance {inst.id}: mask {inst.mask.shape} != frame {(height, width)}")
        pngs = fg.encode_label_layers(np.stack([i.mask for i in instances])) if instances else []
        with self._locked():
            current = self._read_json(self._current_path(view, frame))
            cur_rev = int(current["revision"]) if current else 0
            if int(base_revision) != cur_rev:
                raise ConflictError(view, frame, int(base_revision), cur_rev)
            rev = cur_rev + 1
            stem = f"{_frame(frame):06d}.r{rev:04d}"
            rel_layers = [f"revisions/{stem}.l{k}.png" for k in range(len(pngs))]
            for rel, png in zip(rel_layers, pngs, strict=True):
                write_bytes(self._view_dir(view) / rel, png)
            keep_reviewed = bool(current["reviewed"]) if current else False
            doc = self._doc(view, frame, rev, cur_rev, keep_reviewed if reviewed is None else bool(reviewed),
                            source, width, height, instances, rel_layers, extra)
            self._commit(view, doc)
        return self._record(view, doc, instances)

    def set_reviewed(self, view: View, frame: int, reviewed: bool, *, base_revision: int,
                     source: str = "accept") -> FrameRecord:
        """A new revision that only changes the reviewed flag (it shares the masks of the one before)."""
        with self._locked():
            current = self._read_json(self._current_path(view, frame))
            cur_rev = int(current["revision"]) if current else 0
            if current is None or int(base_revision) != cur_rev:
                raise ConflictError(view, frame, int(base_revision), cur_rev)
            doc = {**current, "revision": cur_rev + 1, "base_revision": cur_rev, "reviewed": bool(reviewed),
                   "source": source, "saved_at": time.time()}
            self._commit(view, doc)
            return self._decode(view, doc)  # the masks are the previous revision's, read under the lock

    def _doc(self, view: View, frame: int, rev: int, base: int, reviewed: bool, source: str, width: int,
             height: int, instances: list[Instance], layers: list[str],
             extra: dict[str, Any] | None) -> dict[str, Any]:
        return {
            "format": FORMAT, "episode": self.episode_path.name, "view": view, "frame": _frame(frame),
            "revision": rev, "base_revision": base, "reviewed": reviewed, "source": source,
            "saved_at": time.time(), "width": int(width), "height": int(height),
            "instances": [{"id": int(i.id), "class": i.cls, "name": i.name} for i in instances],
            "layers": layers, "extra": dict(extra or {}),
        }  # fmt: skip

    def _commit(self, view: View, doc: dict[str, Any]) -> None:
        frame, rev = int(doc["frame"]), int(doc["revision"])
        write_json(self._revision_path(view, frame, rev), doc)
        write_json(self._current_path(view, frame), doc)  # the commit point


def _frame(frame: int) -> int:
    f = int(frame)
    if f < 0:
        raise ValueError(f"frame index must be >= 0, got {frame}")
    return f


def _status(doc: dict[str, Any]) -> FrameStatus:
    return FrameStatus(int(doc["revision"]), bool(doc["reviewed"]), str(doc["source"]),
                       float(doc.get("saved_at", 0.0)))


# --- what a frame's annotation is --------------------------------------------------------------------
RecordedSource = Literal["auto", "proposals", "ground_truth"]


@dataclass
class FrameAnnotation:
    """The instances of one view of one frame as the operator and the exporter see them.

    `source` says where they come from: "correction" (a saved record), "proposals" (recorded segmenter
    output), "ground_truth" (the sim's instance ids, grouped as the sim segmenter groups them) or "none".
    """

    view: View
    frame: int
    width: int
    height: int
    instances: list[Instance]
    source: str
    record: FrameRecord | None = None
    recorded_sources: list[str] = field(default_factory=list)  # what the recording offers for this view

    @property
    def revision(self) -> int:
        return self.record.revision if self.record else 0

    @property
    def reviewed(self) -> bool:
        return bool(self.record and self.record.reviewed)


def recorded_instances(rv: RecordedView, source: RecordedSource = "auto") -> tuple[list[Instance], str]:
    """The recording's own annotation of one view: its proposals, else (sim) the ground truth."""
    if source in ("auto", "proposals") and rv.proposals is not None:
        return instances_from_proposals(rv.proposals), "proposals"
    if source in ("auto", "ground_truth") and rv.seg is not None and rv.seg_ids:
        from obeyed_core.segment.sim import SimSegmenter

        h, w = rv.seg.shape
        rgb = np.broadcast_to(np.zeros(3, np.uint8), (h, w, 3))  # the segmenter reads only the size
        cam = CameraFrame(rgb=rgb, K=np.eye(3), T_world_cam=np.eye(4), seg=rv.seg, seg_ids=rv.seg_ids)
        return instances_from_proposals(SimSegmenter().segment(cam)), "ground_truth"
    return [], "none"


def recorded_frame(reader: EpisodeReader, frame: int) -> EpisodeFrame:
    """Step `frame` with its proposals and ground-truth segmentation decoded (no images).

    When a view has a segmentation image but no id map in force, the map is taken from the episode's
    "segmentation" metadata (written at finish): the /segmentation_info message of a view can be shadowed
    by another view's message at the same log time.
    """
    fr = reader.frame(frame, include=("proposals", "seg"))
    for view in VIEWS:
        rv = fr.view(view)
        if rv.seg is not None and not rv.seg_ids:
            rv.seg_ids = _metadata_seg_ids(reader, view)
    return fr


def _metadata_seg_ids(reader: EpisodeReader, view: View) -> dict[int, SegInfo] | None:
    md = reader.metadata.get("segmentation")
    if not md:
        return None
    try:
        items = json.loads(md["json"]).get(view) if "json" in md else json.loads(md.get(view, "null"))
        return {int(d["id"]): SegInfo(str(d["name"]), d["kind"]) for d in items} if items else None
    except (ValueError, TypeError, KeyError):
        return None


def image_size(reader: EpisodeReader, view: View, frame: int) -> tuple[int, int]:
    """(width, height) of a recorded view from its calibration message (no image decoded)."""
    msg = reader.step_message(f"/{view}/calibration", frame)
    if msg is None:
        raise ValueError(f"{reader.path.name}: {view} frame {frame} has no calibration message")
    return int(msg["width"]), int(msg["height"])


def recorded_offers(rv: RecordedView) -> list[str]:
    """What the recording offers as a starting point for one view: "proposals" and/or "ground_truth"."""
    return [s for s, ok in (("proposals", rv.proposals is not None),
                            ("ground_truth", rv.seg is not None and bool(rv.seg_ids))) if ok]


def saved_annotation(reader: EpisodeReader, record: FrameRecord) -> FrameAnnotation:
    """The annotation a save just wrote, as the operator sees it (from `record`, never a re-read)."""
    rv = recorded_frame(reader, record.frame).view(record.view)
    return FrameAnnotation(record.view, record.frame, record.width, record.height, record.instances,
                           "correction", record, recorded_offers(rv))


def frame_annotation(
    reader: EpisodeReader,
    store: AnnotationStore,
    view: View,
    frame: int,
    *,
    source: RecordedSource | Literal["correction"] = "correction",
) -> FrameAnnotation:
    """Corrected masks where they exist, the recorded ones otherwise.

    `source="correction"` (default) prefers a saved record; the other values skip it and read what the
    recording holds ("auto": proposals, else ground truth), e.g. to start a frame over.
    """
    if not 0 <= frame < len(reader):
        raise IndexError(f"frame {frame} out of range (episode has {len(reader)} frames)")
    record = store.load(view, frame) if source == "correction" else None
    rv = recorded_frame(reader, frame).view(view)
    if record is not None:
        return FrameAnnotation(view, frame, record.width, record.height, record.instances, "correction",
                               record, recorded_offers(rv))
    instances, got = recorded_instances(rv, "auto" if source == "correction" else source)
    w, h = image_size(reader, view, frame)
    return FrameAnnotation(view, frame, w, h, instances, got, None, recorded_offers(rv))
