"""Random access to a recorded episode, finished or cut off by a crash.

On open the reader builds an index: topic -> log time -> (chunk, offset of the message in the chunk).
A finished file's summary lists every chunk and where its message indexes are, so opening reads only
those indexes (a few kB per chunk), never the images. A file without a summary (a crashed ".part") is
walked record by record up to the first cut-off one, reading the message indexes that follow each chunk;
everything before the cut is usable.
Step i is the i-th /joint_states log time (the writer's commit record, see writer.py); reading step i
decompresses the one or two chunks that hold it (a small LRU cache keeps scrubbing cheap).
"""

from __future__ import annotations

import io
import json
import struct
import threading
import zlib
from collections import OrderedDict
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Metadata, Schema

from obeyed_core.grounded_json import GroundingRecord
from obeyed_core.record import foxglove as fg
from obeyed_core.record.writer import STEP_TOPIC, camera_frame_id
from obeyed_core.types import VIEWS, CameraFrame, Observation, Proposals, SegInfo, View

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4
#: Per-view layers and global fields `frame(include=...)` understands.
VIEW_LAYERS: tuple[str, ...] = ("rgb", "depth", "seg", "calibration", "grounded", "marks", "proposals")
GLOBAL_FIELDS: tuple[str, ...] = ("grounding", "tf", "instruction", "action", "joint_states")


class CorruptEpisode(McapError):
    """The file is not a readable MCAP (bad magic, no header)."""


@dataclass(frozen=True)
class _ChunkRef:
    offset: int  # file offset of the Chunk record's opcode


@dataclass(frozen=True)
class _Loc:
    chunk: int  # index into EpisodeReader._chunks; -1 = a top-level (unchunked) message
    offset: int  # message record offset in the chunk's decompressed records, or in the file


@dataclass
class RecordedView:
    """One camera at one step, decoded; None where the episode did not record that layer."""

    rgb: np.ndarray | None = None  # H x W x 3 uint8
    depth: np.ndarray | None = None  # H x W float32 metres, 0 = no return
    seg: np.ndarray | None = None  # H x W int32 instance ids
    seg_ids: dict[int, SegInfo] | None = None
    grounded: np.ndarray | None = None  # H x W x 3 uint8, what the policy saw
    marks: dict[str, Any] | None = None  # the foxglove.ImageAnnotations message
    proposals: Proposals | None = None
    K: np.ndarray | None = None  # 3 x 3
    T_world_cam: np.ndarray | None = None  # 4 x 4, OpenCV camera convention

    def camera_frame(self, stamp: float = 0.0) -> CameraFrame:
        """Back to the pipeline's input type (to re-run grounding on a recorded episode)."""
        if self.rgb is None or self.K is None or self.T_world_cam is None:
            raise ValueError("camera_frame needs rgb, calibration and tf")
        return CameraFrame(rgb=self.rgb, K=self.K, T_world_cam=self.T_world_cam, depth=self.depth,
                           seg=self.seg, seg_ids=self.seg_ids, stamp=stamp)


@dataclass
class EpisodeFrame:
    """Everything recorded at one step."""

    index: int
    stamp: float  # seconds since the episode started
    base: RecordedView
    wrist: RecordedView
    joint_names: list[str] = field(default_factory=list)
    q: np.ndarray | None = None  # 7: six joint angles + gripper
    action: np.ndarray | None = None
    instruction: str = ""
    grounding: GroundingRecord | None = None  # the obeyed.Grounding message, decoded
    transforms: dict[str, np.ndarray] = field(default_factory=dict)  # child frame -> T_world_child

    def view(self, view: View) -> RecordedView:
        return self.base if view == "base" else self.wrist

    def observation(self) -> Observation:
        q = self.q if self.q is not None else np.zeros(7)
        return Observation(self.base.camera_frame(self.stamp), self.wrist.camera_frame(self.stamp), q=q,
                           instruction=self.instruction, stamp=self.stamp)


def metadata_values(md: dict[str, str]) -> dict[str, Any]:
    """A metadata record back to typed values (its "json" entry, see writer.metadata_record)."""
    if "json" in md:
        try:
            return dict(json.loads(md["json"]))
        except (ValueError, TypeError):
            pass
    return dict(md)


def _decompress(chunk: Chunk) -> bytes:
    """The chunk's records, checked against its size and CRC; McapError for anything that is off."""
    if chunk.compression not in ("", "lz4", "zstd"):
        raise McapError(f"unsupported chunk compression {chunk.compression!r}")
    try:
        if chunk.compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(chunk.data)
        elif chunk.compression == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        else:
            data = chunk.data
    except Exception as e:  # lz4 raises RuntimeError, zstandard its ZstdError
        raise McapError(f"{chunk.compression} chunk does not decompress: {e}") from e
    if len(data) != chunk.uncompressed_size:
        raise McapError(f"chunk decompressed to {len(data)} bytes, expected {chunk.uncompressed_size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError("chunk CRC mismatch")
    return data


def _message_header(buf: bytes | memoryview, off: int) -> tuple[int, int, int, int, int]:
    """(channel_id, sequence, log_time, publish_time, data_end) of the Message record at `off`."""
    op, length = struct.unpack_from("<BQ", buf, off)
    if op != Opcode.MESSAGE:
        raise McapError(f"expected a message record at offset {off}, found opcode {op}")
    cid, seq, log_time, pub = struct.unpack_from("<HIQQ", buf, off + 9)
    return cid, seq, log_time, pub, off + 9 + length


class EpisodeReader:
    """Read an episode file: `meta`, `outcome`, `topics`, `counts`, `frame(i)`, `iter_frames()`, series.

    `status` is "ok" for a finished file and "crashed" for one without a summary (then `problems` says
    where reading stopped). Raises CorruptEpisode when nothing is readable.
    """

    def __init__(self, path: str | Path, *, cache_chunks: int = 4) -> None:
        self.path = Path(path)
        self._f = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        self._lock = threading.RLock()
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._cache_size = max(1, cache_chunks)
        self._chunks: list[_ChunkRef] = []
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._index: dict[str, dict[int, _Loc]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.problems: list[str] = []
        #: Messages ignored because their topic already had one at the same log time.
        self.duplicates: dict[str, int] = {}
        self._series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        try:
            self.size = self._f.seek(0, io.SEEK_END)
            self._f.seek(0)
            if self._f.read(len(MAGIC)) != MAGIC:
                raise CorruptEpisode(f"{self.path}: not an MCAP file (bad magic)")
            if self._has_footer():
                self.status = "ok"
                self._index_from_summary()
            else:
                self.status = "crashed"
                self._index_by_scanning()
        except BaseException:
            self._f.close()
            raise
        self.meta: dict[str, Any] = metadata_values(self.metadata.get("episode", {}))
        out = self.metadata.get("outcome")
        self.outcome: dict[str, Any] | None = metadata_values(out) if out is not None else None
        self.step_times = np.array(sorted(self._index.get(STEP_TOPIC, {})), np.int64)
        self._step_set = set(self.step_times.tolist())
        t0 = self.meta.get("start_time_ns")
        self.start_time_ns = int(t0) if isinstance(t0, int) else int(self.step_times[0]) if len(self) else 0
        self.stamps = (self.step_times - self.start_time_ns).astype(np.float64) * 1e-9

    # --- opening --------------------------------------------------------------------------------------
    def _has_footer(self) -> bool:
        if self.size < 2 * len(MAGIC) + _FOOTER_LEN:
            return False
        self._f.seek(self.size - len(MAGIC) - _FOOTER_LEN)
        tail = self._f.read(_FOOTER_LEN + len(MAGIC))
        return tail[-len(MAGIC):] == MAGIC and tail[0] == Opcode.FOOTER

    def _add_message(self, cid: int, log_time: int, loc: _Loc) -> None:
        ch = self.channels.get(cid)
        if ch is None:
            self.problems.append(f"message on unknown channel {cid}")
            return
        by_time = self._index.setdefault(ch.topic, {})
        if log_time in by_time:
            self.duplicates[ch.topic] = self.duplicates.get(ch.topic, 0) + 1
        else:
            by_time[log_time] = loc

    def _index_from_summary(self) -> None:
        self._f.seek(0)
        reader = make_reader(self._f)
        try:
            summary = reader.get_summary()
        except (McapError, ValueError, struct.error, UnicodeDecodeError) as e:
            self.problems.append(f"footer present but the summary does not decode: {e}")
            summary = None
        if summary is None:
            self.status = "crashed"
            self._index_by_scanning()
            return
        self.schemas, self.channels = dict(summary.schemas), dict(summary.channels)
        for md in reader.iter_metadata():
            self.metadata[md.name] = dict(md.metadata)
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            k = len(self._chunks)
            self._chunks.append(_ChunkRef(ci.chunk_start_offset))
            if not ci.message_index_offsets:
                for cid, log_time, loc in self._scan_chunk(k, self._read_chunk(k)):
                    self._add_message(cid, log_time, loc)
                continue
            self._f.seek(min(ci.message_index_offsets.values()))
            buf = self._f.read(ci.message_index_length)
            pos = 0
            while pos + 15 <= len(buf):
                op, length = struct.unpack_from("<BQ", buf, pos)
                if op == Opcode.MESSAGE_INDEX:
                    cid, nbytes = struct.unpack_from("<HI", buf, pos + 9)
                    pairs = np.frombuffer(buf, "<u8", count=nbytes // 8, offset=pos + 15).reshape(-1, 2)
                    for log_time, off in pairs.tolist():
                        self._add_message(cid, log_time, _Loc(k, off))
                pos += 9 + length

    def _index_by_scanning(self) -> None:
        """Walk the top-level records of a file without a summary, up to the first cut-off one.

        A crash can only cut the last record short (each record reaches the file in one write), so the
        Message Index records that follow each chunk are trusted and chunks are not decompressed; only
        a chunk whose indexes are missing (killed between the two writes) is, and the first chunks, for
        the Channel records that map channel ids to topics.
        """
        pos = len(MAGIC)
        f = self._f
        entries: list[tuple[int, int, _Loc]] = []  # (channel id, log time, where)
        indexed: set[int] = set()  # chunks whose message-index group is complete (another record follows)
        from_index: list[tuple[int, np.ndarray, int]] = []  # (channel id, [log time, offset] pairs, chunk)
        while True:
            f.seek(pos)
            head = f.read(9)
            if len(head) < 9:
                if pos < self.size:
                    self.problems.append(f"truncated record header at byte {pos}")
                break
            op, length = struct.unpack("<BQ", head)
            end = pos + 9 + length
            if end > self.size:
                self.problems.append(f"record (opcode {op:#04x}) at byte {pos} is cut off at {self.size}")
                break
            if op != Opcode.MESSAGE_INDEX and self._chunks:
                indexed.add(len(self._chunks) - 1)
            if op == Opcode.FOOTER:
                break
            try:
                if op == Opcode.CHUNK:
                    self._chunks.append(_ChunkRef(pos))
                elif op == Opcode.MESSAGE_INDEX and self._chunks:
                    k = len(self._chunks) - 1
                    buf = f.read(length)
                    cid, nbytes = struct.unpack_from("<HI", buf, 0)
                    pairs = np.frombuffer(buf, "<u8", count=nbytes // 8, offset=6).reshape(-1, 2)
                    from_index.append((cid, pairs, k))
                elif op == Opcode.METADATA:
                    md = Metadata.read(ReadDataStream(f))
                    self.metadata[md.name] = dict(md.metadata)
                elif op == Opcode.SCHEMA:
                    sch = Schema.read(ReadDataStream(f))
                    self.schemas[sch.id] = sch
                elif op == Opcode.CHANNEL:
                    c = Channel.read(ReadDataStream(f))
                    self.channels[c.id] = c
                elif op == Opcode.MESSAGE:
                    cid, _, log_time, _ = struct.unpack("<HIQQ", f.read(22))
                    entries.append((cid, log_time, _Loc(-1, pos)))
            except (McapError, ValueError, struct.error, UnicodeDecodeError) as e:
                self.problems.append(f"record (opcode {op:#04x}) at byte {pos} does not decode: {e}")
                break
            pos = end
        if pos <= len(MAGIC):
            raise CorruptEpisode(f"{self.path}: no readable MCAP records")
        for cid, pairs, k in from_index:
            if k in indexed:  # the last group may have been cut short: that chunk is scanned instead
                entries += [(cid, lt, _Loc(k, off)) for lt, off in pairs.tolist()]
        for k in range(len(self._chunks)):
            if k not in indexed:
                try:
                    entries += self._scan_chunk(k, self._read_chunk(k))
                except McapError as e:
                    self.problems.append(f"chunk at byte {self._chunks[k].offset} does not decode: {e}")
                    entries = [e_ for e_ in entries if e_[2].chunk < k]
                    del self._chunks[k:]
                    break
        for k in sorted(indexed):
            if all(cid in self.channels for cid, _, _ in entries):
                break
            if k < len(self._chunks):
                self._scan_chunk(k, self._read_chunk(k), messages=False)
        for cid, log_time, loc in entries:
            self._add_message(cid, log_time, loc)

    def _scan_chunk(self, k: int, data: bytes, *, messages: bool = True) -> list[tuple[int, int, _Loc]]:
        """Register the chunk's schemas and channels; return its messages as (channel, log time, where)."""
        out: list[tuple[int, int, _Loc]] = []
        pos, n = 0, len(data)
        while pos + 9 <= n:
            op, length = struct.unpack_from("<BQ", data, pos)
            body = pos + 9
            if body + length > n:
                raise McapError(f"chunk {k}: record at {pos} overruns the chunk")
            if op == Opcode.MESSAGE and messages:
                cid, _, log_time, _ = struct.unpack_from("<HIQQ", data, body)
                out.append((cid, log_time, _Loc(k, pos)))
            elif op == Opcode.CHANNEL:
                c = Channel.read(ReadDataStream(io.BytesIO(data[body : body + length])))
                self.channels[c.id] = c
            elif op == Opcode.SCHEMA:
                sch = Schema.read(ReadDataStream(io.BytesIO(data[body : body + length])))
                self.schemas[sch.id] = sch
            pos = body + length
        return out

    def _read_chunk(self, k: int) -> bytes:
        with self._lock:
            data = self._cache.get(k)
            if data is not None:
                self._cache.move_to_end(k)
                return data
            self._f.seek(self._chunks[k].offset)
            op, _ = struct.unpack("<BQ", self._f.read(9))
            if op != Opcode.CHUNK:
                raise McapError(f"expected a chunk at byte {self._chunks[k].offset}, found opcode {op}")
            data = _decompress(Chunk.read(ReadDataStream(self._f)))
            self._cache[k] = data
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
            return data

    def verify_chunks(self) -> list[str]:
        """Decompress every chunk and check its CRC (a full pass over the file, ~1 s per GB)."""
        problems = []
        for k in range(len(self._chunks)):
            try:
                with self._lock:
                    self._f.seek(self._chunks[k].offset + 9)
                    _decompress(Chunk.read(ReadDataStream(self._f)))
            except (McapError, ValueError, struct.error, RuntimeError) as e:
                problems.append(f"chunk {k} at byte {self._chunks[k].offset}: {e}")
        return problems

    # --- lifetime -------------------------------------------------------------------------------------
    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> EpisodeReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # --- what is in the file --------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.step_times)

    @property
    def topics(self) -> dict[str, str]:
        """topic -> schema name, for every channel in the file."""
        out = {}
        for ch in self.channels.values():
            s = self.schemas.get(ch.schema_id)
            out[ch.topic] = s.name if s is not None else ""
        return out

    @property
    def message_counts(self) -> dict[str, int]:
        """Readable messages per topic, complete steps or not."""
        return {t: len(self._index.get(t, {})) for t in self.topics}

    @property
    def counts(self) -> dict[str, int]:
        """Messages per topic that belong to a complete step (the frame count of per-step channels)."""
        return {t: sum(1 for lt in self._index.get(t, {}) if lt in self._step_set) for t in self.topics}

    @property
    def chunk_offsets(self) -> list[int]:
        """File offset of every readable chunk, in file order."""
        return [c.offset for c in self._chunks]

    @property
    def duration_s(self) -> float:
        return float(self.stamps[-1] - self.stamps[0]) if len(self) > 1 else 0.0

    def log_times(self, topic: str) -> np.ndarray:
        return np.array(sorted(self._index.get(topic, {})), np.int64)

    # --- raw access -----------------------------------------------------------------------------------
    def _raw(self, loc: _Loc) -> tuple[int, int, int, int, bytes]:
        """(channel_id, sequence, log_time, publish_time, data) of an indexed message."""
        with self._lock:
            if loc.chunk < 0:
                self._f.seek(loc.offset)
                head = self._f.read(9 + 22)
                cid, seq, lt, pub, end = _message_header(head, 0)
                return cid, seq, lt, pub, self._f.read(end - 31)
            buf = self._read_chunk(loc.chunk)
            cid, seq, lt, pub, end = _message_header(buf, loc.offset)
            return cid, seq, lt, pub, buf[loc.offset + 31 : end]

    def message(self, topic: str, log_time: int) -> dict[str, Any] | None:
        """The decoded JSON message of `topic` at `log_time`, or None when there is none."""
        loc = self._index.get(topic, {}).get(int(log_time))
        return None if loc is None else json.loads(self._raw(loc)[4])

    def step_message(self, topic: str, i: int) -> dict[str, Any] | None:
        return self.message(topic, int(self.step_times[self._check(i)]))

    def iter_raw(self) -> Iterator[tuple[str, int, int, int, bytes]]:
        """(topic, log_time, publish_time, sequence, data) of every indexed message, in file order."""
        def file_order(loc: _Loc) -> tuple[int, int]:
            return (loc.offset, 0) if loc.chunk < 0 else (self._chunks[loc.chunk].offset, loc.offset)

        locs = sorted(((loc, topic) for topic, by_time in self._index.items() for loc in by_time.values()),
                      key=lambda lt: file_order(lt[0]))
        for loc, topic in locs:
            _, seq, lt, pub, data = self._raw(loc)
            yield topic, lt, pub, seq, data

    def _check(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"step {i} out of range (episode has {n} steps)")
        return i % n

    # --- decoded access -------------------------------------------------------------------------------
    def seg_ids(self, view: View, log_time: int | None = None) -> dict[int, SegInfo] | None:
        """Ground-truth id map of `view` in force at `log_time` (default: the last one recorded)."""
        times = self.log_times("/segmentation_info")
        if log_time is not None:
            times = times[times <= log_time]
        if len(times):
            msg = self.message("/segmentation_info", int(times[-1]))
            items = (msg or {}).get("views", {}).get(view)
        else:
            items = metadata_values(self.metadata.get("segmentation", {})).get(view)
        if not items:
            return None
        return {int(d["id"]): SegInfo(d["name"], d["kind"]) for d in items}

    def frame(self, i: int, *, include: Collection[str] | None = None) -> EpisodeFrame:
        """Step `i` decoded. `include` limits decoding to some of VIEW_LAYERS / GLOBAL_FIELDS (all by default)."""
        i = self._check(i)
        lt = int(self.step_times[i])
        want = set(VIEW_LAYERS + GLOBAL_FIELDS) if include is None else set(include)
        unknown = want - set(VIEW_LAYERS + GLOBAL_FIELDS)
        if unknown:
            raise ValueError(f"unknown layers {sorted(unknown)}; choose from {VIEW_LAYERS + GLOBAL_FIELDS}")
        transforms: dict[str, np.ndarray] = {}
        if "tf" in want or "calibration" in want:
            tf = self.message("/tf", lt)
            transforms = fg.transforms_from_message(tf) if tf else {}
        views = {v: self._view(v, lt, want, transforms) for v in VIEWS}
        fr = EpisodeFrame(index=i, stamp=float(self.stamps[i]), base=views["base"], wrist=views["wrist"],
                          transforms=transforms if "tf" in want else {})
        if "joint_states" in want and (js := self.message(STEP_TOPIC, lt)) is not None:
            fr.joint_names, fr.q = list(js["name"]), np.asarray(js["position"], np.float64)
        if "action" in want and (a := self.message("/action", lt)) is not None:
            fr.action = np.asarray(a["target"], np.float64)
        if "instruction" in want and (ins := self.message("/instruction", lt)) is not None:
            fr.instruction = ins["text"]
        if "grounding" in want and (g := self.message("/grounding", lt)) is not None:
            try:
                fr.grounding = GroundingRecord.from_dict(g)
            except (ValueError, TypeError, AttributeError) as e:
                raise CorruptEpisode(f"{self.path.name}: step {i}: unreadable /grounding message ({e})") from e
        return fr

    def _view(self, view: View, lt: int, want: set[str], transforms: dict[str, np.ndarray]) -> RecordedView:
        rv = RecordedView()
        if "rgb" in want and (m := self.message(f"/{view}/rgb", lt)) is not None:
            rv.rgb = fg.decode_compressed_image(m)
        if "depth" in want and (m := self.message(f"/{view}/depth", lt)) is not None:
            rv.depth = fg.mm_to_depth(fg.decode_raw_image(m))
        if "seg" in want and (m := self.message(f"/{view}/seg", lt)) is not None:
            rv.seg = fg.decode_raw_image(m).astype(np.int32)
            rv.seg_ids = self.seg_ids(view, lt)
        if "grounded" in want and (m := self.message(f"/{view}/grounded", lt)) is not None:
            rv.grounded = fg.decode_compressed_image(m)
        if "marks" in want:
            rv.marks = self.message(f"/{view}/marks", lt)
        if "proposals" in want and (m := self.message(f"/{view}/proposals", lt)) is not None:
            rv.proposals = fg.proposals_from_message(m)
        if "calibration" in want:
            if (m := self.message(f"/{view}/calibration", lt)) is not None:
                rv.K = np.asarray(m["K"], np.float64).reshape(3, 3)
            rv.T_world_cam = transforms.get(camera_frame_id(view))
        return rv

    def iter_frames(self, *, include: Collection[str] | None = None) -> Iterator[EpisodeFrame]:
        for i in range(len(self)):
            yield self.frame(i, include=include)

    # --- time series ----------------------------------------------------------------------------------
    def _series_of(self, topic: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(seconds, values) of a small per-step vector topic, decoding one chunk at a time."""
        if topic not in self._series:
            locs = sorted((loc.chunk, loc.offset, lt) for lt, loc in self._index.get(topic, {}).items()
                          if lt in self._step_set)
            times, rows = [], []
            for chunk, off, lt in locs:
                rows.append(json.loads(self._raw(_Loc(chunk, off))[4])[key])
                times.append((lt - self.start_time_ns) * 1e-9)
            order = np.argsort(times)
            t = np.asarray(times, np.float64)[order]
            width = max((len(r) for r in rows), default=0)
            vals = np.full((len(rows), width), np.nan)
            for j, r in enumerate(rows):
                vals[j, : len(r)] = r
            self._series[topic] = (t, vals[order])
        return self._series[topic]

    def _stored_series(self, t_key: str, v_key: str, expected: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The writer's "series" metadata, if present and consistent with the indexed messages."""
        s = metadata_values(self.metadata.get("series", {}))
        t, v = s.get(t_key), s.get(v_key)
        if not isinstance(t, list) or not isinstance(v, list) or len(t) != expected or len(v) != expected:
            return None
        width = max((len(r) for r in v), default=0)
        vals = np.full((len(v), width), np.nan)
        for j, r in enumerate(v):
            vals[j, : len(r)] = r
        return np.asarray(t, np.float64), vals

    def joint_series(self, *, decode: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(t [N] seconds, q [N x 7]) for plotting; from the "series" metadata unless `decode`."""
        stored = None if decode else self._stored_series("t", "q", len(self))
        return stored if stored is not None else self._series_of(STEP_TOPIC, "position")

    def action_series(self, *, decode: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(t [M] seconds, action [M x D]) over the steps that recorded an action."""
        stored = None if decode else self._stored_series("action_t", "action", self.counts.get("/action", 0))
        return stored if stored is not None else self._series_of("/action", "target")
