"""One MCAP file per episode, readable in Foxglove and after a crash.

Layout (topic -> schema; `<view>` is base or wrist; JSON message encoding throughout):

  /<view>/rgb          foxglove.CompressedImage  JPEG (quality 90)
  /<view>/depth        foxglove.RawImage         16UC1, millimetres, 0 = no return
  /<view>/seg          foxglove.RawImage         16UC1 ground-truth instance ids (ids -> /segmentation_info)
  /<view>/calibration  foxglove.CameraCalibration
  /<view>/grounded     foxglove.CompressedImage  PNG of the masked colorized depth the policy sees
  /<view>/marks        foxglove.ImageAnnotations  outline + number per proposal, selected ones highlighted
  /<view>/proposals    obeyed.Proposals          masks as PNG uint16 label layers (for mask correction)
  /grounding           obeyed.Grounding
  /tf                  foxglove.FrameTransforms  world -> base_camera, wrist_camera (, tcp)
  /instruction         obeyed.Instruction
  /action              obeyed.Action
  /segmentation_info   obeyed.SegmentationInfo   when the id map changes (not per step)
  /joint_states        obeyed.JointState         written last in every step: the step's commit record

/tf uses foxglove.FrameTransforms (the array form of foxglove.FrameTransform, which Foxglove reads the
same way) so that it, too, has exactly one message per step.

Every per-step message has the same log time, so step i is the i-th /joint_states log time; a step whose
/joint_states did not reach the file is incomplete and readers drop it. MCAP metadata: "episode" (the meta
given here, written first), "outcome", "segmentation" (the last id map) and "series" (joint and action time
series for plots) at finish.

Size: a 30 s, 10 Hz episode of two 720x540 views is ~62 MB with zstd chunks (~100 MB with lz4): JPEG
colour, 16-bit millimetre depth, PNG for the mostly black grounded images and the mask labels. Depth and
segmentation stay foxglove.RawImage 16UC1, which Foxglove colour-maps, although 16-bit PNG would be
smaller: Foxglove decodes CompressedImage through the browser, which drops 16-bit PNGs to 8 bits. Chunk
compression recovers most of the difference: zstd shrinks the base64 of sim depth 15-60x and of instance
ids > 250x, so colour JPEGs are half of the file.

Crash safety: the file is written as "<name>.mcap.part" through an unbuffered file, so each chunk the
mcap writer closes (every `chunk_size` bytes) is in the OS the moment it is written; a SIGKILL loses only
the chunk still in memory, and the plain mcap NonSeekingReader streams everything before the cut. `finish` writes the summary, fsyncs and renames to "<name>.mcap"
atomically. `catalog.check_episode(..., recover=True)` turns a left-over ".part" into a valid file.

Why one module of ~400 lines: it is the writer of this one layout (topics, metadata records, the crash-safe
file), which the text above documents in full; the message formats are in record/foxglove.py.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from mcap.writer import CompressionType, Writer

try:
    import fcntl
except ImportError:  # Windows: no advisory locks, a live recording lists as crashed
    fcntl = None  # type: ignore[assignment]

from obeyed_core.episode.meta import EpisodeMeta, Outcome
from obeyed_core.grounded_json import grounded_to_dict
from obeyed_core.record import foxglove as fg
from obeyed_core.types import VIEWS, CameraFrame, GroundedObservation, Observation, SegInfo, View

FORMAT = "obeyed-episode/1"
PART_SUFFIX = ".part"
#: The mcap writer closes a chunk once its uncompressed size passes this: about half a step of two
#: 720x540 views (each raw depth / seg image is ~1 MB of base64), so a crash loses ~one step.
DEFAULT_CHUNK_SIZE = 2 * 1024 * 1024
Compression = Literal["auto", "zstd", "lz4", "none"]
_Step = tuple[float, Observation, GroundedObservation | None, np.ndarray | None, np.ndarray | None]

TOPIC_SCHEMAS: dict[str, str] = {
    **{f"/{v}/rgb": fg.COMPRESSED_IMAGE for v in VIEWS},
    **{f"/{v}/depth": fg.RAW_IMAGE for v in VIEWS},
    **{f"/{v}/seg": fg.RAW_IMAGE for v in VIEWS},
    **{f"/{v}/calibration": fg.CAMERA_CALIBRATION for v in VIEWS},
    **{f"/{v}/grounded": fg.COMPRESSED_IMAGE for v in VIEWS},
    **{f"/{v}/marks": fg.IMAGE_ANNOTATIONS for v in VIEWS},
    **{f"/{v}/proposals": fg.PROPOSALS for v in VIEWS},
    "/grounding": fg.GROUNDING,
    "/tf": fg.FRAME_TRANSFORMS,
    "/instruction": fg.INSTRUCTION,
    "/action": fg.ACTION,
    "/segmentation_info": fg.SEGMENTATION_INFO,
    "/joint_states": fg.JOINT_STATE,
}
#: The step clock: one message per recorded step, written after every other message of that step.
STEP_TOPIC = "/joint_states"
#: Topics with at most one message per step at the step's log time (all but /segmentation_info).
STEP_TOPICS: tuple[str, ...] = tuple(t for t in TOPIC_SCHEMAS if t != "/segmentation_info")
#: Written only for steps recorded with a GroundedObservation; they agree with each other.
GROUNDING_TOPICS: tuple[str, ...] = (
    "/grounding", *(f"/{v}/{k}" for v in VIEWS for k in ("grounded", "marks", "proposals"))
)


def camera_frame_id(view: View) -> str:
    return f"{view}_camera"


def part_path(path: Path) -> Path:
    return path.with_name(path.name + PART_SUFFIX)


def is_recording(path: Path) -> bool:
    """Whether a recorder (in any process) is still writing this ".part" file."""
    if fcntl is None or not path.name.endswith(PART_SUFFIX):
        return False
    try:
        with open(path, "rb") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    return False


def pick_compression(choice: Compression = "auto") -> CompressionType:
    """zstd or lz4 if their module imports (the mcap package needs `zstandard` / `lz4`), else none."""
    have = {"zstd": _importable("zstandard"), "lz4": _importable("lz4.frame"), "none": True}
    order = ["zstd", "lz4", "none"] if choice == "auto" else [choice]
    for c in order:
        if have[c]:
            return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[c]
    raise RuntimeError(f"compression {choice!r} needs the {'zstandard' if choice == 'zstd' else 'lz4'} package")


def _importable(module: str) -> bool:
    try:
        __import__(module)
    except ImportError:
        return False
    return True


def metadata_record(values: dict[str, Any]) -> dict[str, str]:
    """MCAP metadata is str -> str: strings as they are (readable in Foxglove), the rest as JSON, and the
    whole dict once more under "json" so readers get the exact types back."""
    if "json" in values:
        raise ValueError('"json" is reserved in episode metadata')
    out = {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()}
    out["json"] = json.dumps(values)
    return out


def _seg_list(seg_ids: dict[int, SegInfo] | None) -> list[dict[str, Any]]:
    return [{"id": int(i), "name": s.name, "kind": s.kind} for i, s in sorted((seg_ids or {}).items())]


def series_record(series: dict[str, list[Any]]) -> dict[str, str]:
    """The joint and action time series once more, as one JSON metadata value, so that a plot needs no
    pass over the image chunks (a few kB against ~0.5 s of decompression for 300 steps)."""
    return {"json": json.dumps(series, separators=(",", ":")), "steps": str(len(series["t"]))}


class _UnbufferedFile:
    """What the mcap Writer writes to: every record goes straight to the OS (a SIGKILL cannot lose it).

    Deliberately not a RawIOBase: the mcap Writer would wrap one in a BufferedWriter.
    """

    def __init__(self, path: Path) -> None:
        self._f = open(path, "xb", buffering=0)  # noqa: SIM115 - closed by close()
        if fcntl is not None:  # held while recording: tells the catalog a ".part" is live, not crashed
            fcntl.flock(self._f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view.nbytes:
            n = self._f.write(view)
            if n is None:
                raise OSError("non-blocking write")
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        """Nothing is buffered in-process."""

    def fsync(self) -> None:
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


class EpisodeRecorder:
    """Records one episode to `<path>` (an ".mcap" name), step by step.

    Args:
        path: the final file name; the recording lives at "<path>.part" until `finish`.
        meta: episode metadata (scenario, seed, protocol, k, background, instruction, target, policy, vlm,
            ... anything JSON-serialisable), stored as the "episode" metadata record before any frame.
        jpeg_quality: colour image quality.
        chunk_size: uncompressed bytes per MCAP chunk, i.e. the most a crash can lose.
        compression: chunk compression; "auto" = zstd, else lz4, else none (what is installed).
        background: encode and write in a worker thread so `add_step` returns at once (JPEG/PNG, zstd
            and CRC work release the GIL, so this overlaps with the control loop on another core). At most
            `queue_size` steps wait; a full queue blocks `add_step` (back-pressure, never unbounded memory).
            A SIGKILL then also loses the queued steps; a worker error is raised by the next call.

    Use as a context manager: leaving the block without `finish` finishes with an outcome that says so
    (and the exception, if any), so what was recorded is kept as a valid file.
    """

    def __init__(
        self,
        path: str | Path,
        meta: EpisodeMeta | dict[str, Any],
        *,
        jpeg_quality: int = 90,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: Compression = "auto",
        background: bool = False,
        queue_size: int = 4,
    ) -> None:
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise ValueError(f"episode files end in .mcap: {self.path}")
        self.part_path = part_path(self.path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; refusing to overwrite a recording")
        if self.part_path.exists():
            raise FileExistsError(
                f"{self.part_path} exists (a crashed recording?); recover it with `obeyed episodes check "
                f"--recover {self.part_path}` or remove it"
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.meta = meta.to_dict() if isinstance(meta, EpisodeMeta) else dict(meta)
        self.jpeg_quality = int(jpeg_quality)
        self.steps = 0
        self.start_time_ns = time.time_ns()
        # Before the file exists: meta that cannot be stored fails here and leaves nothing behind.
        episode_md = metadata_record({**self.meta, "format": FORMAT, "start_time_ns": self.start_time_ns})
        self._last_t: float | None = None
        self._seg_ids: dict[str, list[dict[str, Any]]] = {}
        self._finished = False
        self._series: dict[str, list[Any]] = {"t": [], "q": [], "action_t": [], "action": []}
        self._error: BaseException | None = None
        self._queue: queue.Queue[_Step | None] | None = None
        self._thread: threading.Thread | None = None
        self._file = _UnbufferedFile(self.part_path)
        self._writer = Writer(self._file, chunk_size=int(chunk_size), compression=pick_compression(compression))  # type: ignore[arg-type]
        self._writer.start(profile="", library=f"obeyed-studio {FORMAT}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._writer.add_metadata("episode", episode_md)
        if background:
            self._queue = queue.Queue(maxsize=max(1, int(queue_size)))
            self._thread = threading.Thread(target=self._drain, name=f"record {self.path.name}", daemon=True)
            self._thread.start()

    # --- context manager ------------------------------------------------------------------------------
    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if not self._finished:
            reason = f"error: {exc_type.__name__}: {exc}" if exc_type else "not reported"
            self.finish({"success": False, "abstained": False, "reason": reason})

    # --- writing --------------------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name = TOPIC_SCHEMAS[topic]
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._writer.register_schema(name, fg.SCHEMA_ENCODING, fg.schema_bytes(name))
                self._schemas[name] = sid
            cid = self._writer.register_channel(topic, fg.MESSAGE_ENCODING, sid)
            self._channels[topic] = cid
        return cid

    def _put(self, topic: str, t_ns: int, msg: dict[str, Any]) -> None:
        data = fg.to_json_bytes(msg)
        self._writer.add_message(self._channel(topic), log_time=t_ns, data=data, publish_time=t_ns,
                                 sequence=self.steps)

    def add_step(
        self,
        t: float,
        obs: Observation,
        grounded: GroundedObservation | None = None,
        action: np.ndarray | None = None,
        *,
        T_world_tcp: np.ndarray | None = None,
    ) -> None:
        """Record one control step at `t` seconds since the episode started (strictly increasing).

        In background mode this only queues the step (its arrays are not copied: do not modify them).
        """
        if self._finished:
            raise RuntimeError("episode already finished")
        self._raise_worker_error()
        if not np.isfinite(t) or t < 0 or (self._last_t is not None and t <= self._last_t):
            raise ValueError(f"step time {t} must be finite, >= 0 and after the previous step ({self._last_t})")
        a = None if action is None else np.asarray(action, np.float64)
        if a is not None and a.ndim != 1:
            raise ValueError(f"action must be 1-D (the executed step), got shape {a.shape}")
        self._last_t = float(t)
        if self._queue is not None:
            self._queue.put((float(t), obs, grounded, a, T_world_tcp))
        else:
            self._write_step(float(t), obs, grounded, a, T_world_tcp)

    def _write_step(
        self, t: float, obs: Observation, grounded: GroundedObservation | None, action: np.ndarray | None,
        T_world_tcp: np.ndarray | None,
    ) -> None:  # fmt: skip
        t_ns = self.start_time_ns + round(t * 1e9)
        for view in VIEWS:
            self._add_view(view, t_ns, obs.frame(view), grounded)
        seg_ids: dict[str, list[dict[str, Any]]] = {v: _seg_list(obs.frame(v).seg_ids) for v in VIEWS if obs.frame(v).seg_ids is not None}
        if seg_ids and {**self._seg_ids, **seg_ids} != self._seg_ids:
            self._seg_ids.update(seg_ids)
            self._put("/segmentation_info", t_ns, {"timestamp": fg.stamp(t_ns), "views": dict(self._seg_ids)})
        if grounded is not None:
            self._put("/grounding", t_ns, self._grounding(t_ns, grounded))
        transforms = [("world", camera_frame_id(v), obs.frame(v).T_world_cam) for v in VIEWS]
        if T_world_tcp is not None:
            transforms.append(("world", "tcp", np.asarray(T_world_tcp, np.float64)))
        self._put("/tf", t_ns, fg.frame_transforms(t_ns, transforms))
        text = obs.instruction or (grounded.instruction if grounded is not None else "")
        self._put("/instruction", t_ns, {"timestamp": fg.stamp(t_ns), "text": text})
        if action is not None:
            self._put("/action", t_ns, {"timestamp": fg.stamp(t_ns), "target": action.tolist()})
            self._series["action_t"].append(t)
            self._series["action"].append(action.tolist())
        q = np.asarray(obs.q, np.float64).ravel()
        names = list(fg.JOINT_NAMES) if len(q) == len(fg.JOINT_NAMES) else [f"joint_{i}" for i in range(len(q))]
        self._put(STEP_TOPIC, t_ns, {"timestamp": fg.stamp(t_ns), "name": names, "position": q.tolist()})
        self._series["t"].append(t)
        self._series["q"].append(q.tolist())
        self.steps += 1

    # --- background mode ------------------------------------------------------------------------------
    def _drain(self) -> None:
        assert self._queue is not None
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                if self._error is None:  # after a failure, drop steps rather than write past a hole
                    self._write_step(*item)
            except BaseException as e:  # noqa: BLE001 - handed to the caller's thread
                self._error = e
            finally:
                self._queue.task_done()

    def _raise_worker_error(self) -> None:
        if self._error is not None:
            raise RuntimeError(f"recording {self.path.name} failed in the background") from self._error

    def pending(self) -> int:
        """Steps queued but not yet written (background mode)."""
        return 0 if self._queue is None else self._queue.qsize()

    def _add_view(self, view: View, t_ns: int, cam: CameraFrame, grounded: GroundedObservation | None) -> None:
        fid = camera_frame_id(view)
        self._put(f"/{view}/rgb", t_ns, fg.compressed_image(t_ns, fid, fg.encode_jpeg(cam.rgb, self.jpeg_quality),
                                                          "jpeg"))
        if cam.depth is not None:
            self._put(f"/{view}/depth", t_ns, fg.raw_image(t_ns, fid, fg.depth_to_mm(cam.depth), "16UC1"))
        if cam.seg is not None:
            self._put(f"/{view}/seg", t_ns, fg.raw_image(t_ns, fid, fg.seg_to_u16(cam.seg), "16UC1"))
        self._put(f"/{view}/calibration", t_ns, fg.camera_calibration(t_ns, fid, cam.K, cam.width, cam.height))
        if grounded is not None:
            gv = grounded.view(view)
            self._put(f"/{view}/grounded", t_ns, fg.compressed_image(t_ns, fid, fg.encode_png(gv.image), "png"))
            self._put(f"/{view}/marks", t_ns, fg.image_annotations(t_ns, gv.proposals, gv.selection))
            self._put(f"/{view}/proposals", t_ns, fg.proposals_message(t_ns, fid, gv.proposals))

    @staticmethod
    def _grounding(t_ns: int, g: GroundedObservation) -> dict[str, Any]:
        return {"timestamp": fg.stamp(t_ns), **grounded_to_dict(g)}

    def finish(self, outcome: Outcome | dict[str, Any]) -> Path:
        """Write the outcome (success, abstained, steps, reason, ...) and the summary; rename to `path`."""
        if isinstance(outcome, Outcome):
            outcome = outcome.to_dict()
        if self._finished:
            raise RuntimeError("episode already finished")
        self._finished = True
        if self._queue is not None and self._thread is not None:
            self._queue.put(None)
            self._thread.join()
        try:
            out = {"steps": self.steps, **outcome}
            self._writer.add_metadata("outcome", metadata_record(out))
            if self._seg_ids:
                self._writer.add_metadata("segmentation", metadata_record(self._seg_ids))
            self._writer.add_metadata("series", series_record(self._series))
            self._writer.finish()
            self._file.fsync()
        finally:
            self._file.close()
        os.replace(self.part_path, self.path)
        with contextlib.suppress(OSError):  # make the rename itself durable where the OS allows it
            fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        self._raise_worker_error()  # the frames written before the failure are kept above
        return self.path
