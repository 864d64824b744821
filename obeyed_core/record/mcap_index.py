"""A crash-tolerant index over any MCAP file: channels, schemas, metadata and where every message is.

On open it builds topic -> log time -> (chunk, offset of the message in the chunk). A finished file's
summary lists every chunk and where its message indexes are, so opening reads only those indexes (a few kB
per chunk), never the payloads. A file without a summary (a crashed ".part", a recorder killed mid-write)
is walked record by record up to the first cut-off one, reading the message indexes that follow each chunk;
everything before the cut is usable and `problems` says where reading stopped. Reading a message
decompresses the chunk that holds it (a small LRU cache keeps random access cheap).

Nothing here knows what the topics mean: `record.reader.EpisodeReader` decodes OBEYED episodes on top of
it, and `datasets.mcap_source` reads other tools' recordings through it.

Why one module of ~400 lines: it is one index, filled either from the summary or, after a crash, by walking
the records; both fill the same tables that every lookup reads, so the two ways in stay beside them.
"""

from __future__ import annotations

import io
import json
import struct
import threading
import zlib
from collections import OrderedDict
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Metadata, Schema

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4


class CorruptMcap(McapError):
    """The file is not a readable MCAP (bad magic, no readable record)."""


@dataclass(frozen=True)
class _ChunkRef:
    offset: int  # file offset of the Chunk record's opcode


@dataclass(frozen=True)
class _Loc:
    chunk: int  # index into McapIndex._chunks; -1 = a top-level (unchunked) message
    offset: int  # message record offset in the chunk's decompressed records, or in the file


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


class McapIndex:
    """Open and index an MCAP file; see the module docstring.

    `status` is "ok" for a file with a readable summary and "crashed" for one read by scanning. Raises
    CorruptMcap when nothing is readable. Thread-safe for reading (one lock around the file).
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
        #: What could not be read, and where reading stopped (empty for a whole, finished file).
        self.problems: list[str] = []
        #: Messages ignored because their topic already had one at the same log time.
        self.duplicates: dict[str, int] = {}
        try:
            self.size = self._f.seek(0, io.SEEK_END)
            self._f.seek(0)
            if self._f.read(len(MAGIC)) != MAGIC:
                raise CorruptMcap(f"{self.path}: not an MCAP file (bad magic)")
            if self._has_footer():
                self.status: Literal["ok", "crashed"] = "ok"
                self._index_from_summary()
            else:
                self.status = "crashed"
                self._index_by_scanning()
        except BaseException:
            self._f.close()
            raise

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
        entries: list[tuple[int, int, _Loc]] = []  # (channel id, log time, where)
        indexed: set[int] = set()  # chunks whose message-index group is complete (another record follows)
        from_index: list[tuple[int, np.ndarray, int]] = []  # (channel id, [log time, offset] pairs, chunk)
        pos = self._walk_records(entries, indexed, from_index)
        if pos <= len(MAGIC):
            raise CorruptMcap(f"{self.path}: no readable MCAP records")
        entries = self._chunk_entries(entries, indexed, from_index)
        for k in sorted(indexed):
            if all(cid in self.channels for cid, _, _ in entries):
                break
            if k < len(self._chunks):
                self._scan_chunk(k, self._read_chunk(k), messages=False)
        for cid, log_time, loc in entries:
            self._add_message(cid, log_time, loc)

    def _walk_records(
        self, entries: list[tuple[int, int, _Loc]], indexed: set[int],
        from_index: list[tuple[int, np.ndarray, int]],
    ) -> int:
        """Read records from the magic on until the footer, the end, or the first record that is cut off or
        does not decode (noted in `problems`); returns the byte where the readable part ends. A chunk counts
        as indexed once any record other than a Message Index follows it."""
        pos = len(MAGIC)
        f = self._f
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
                self._read_record(op, pos, length, entries, from_index)
            except (McapError, ValueError, struct.error, UnicodeDecodeError) as e:
                self.problems.append(f"record (opcode {op:#04x}) at byte {pos} does not decode: {e}")
                break
            pos = end
        return pos

    def _read_record(
        self, op: int, pos: int, length: int, entries: list[tuple[int, int, _Loc]],
        from_index: list[tuple[int, np.ndarray, int]],
    ) -> None:
        """One top-level record, its header already read: a chunk is only located (not decompressed), a
        Message Index kept for its chunk, metadata, schemas and channels registered, a loose message listed."""
        f = self._f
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

    def _chunk_entries(
        self, entries: list[tuple[int, int, _Loc]], indexed: set[int],
        from_index: list[tuple[int, np.ndarray, int]],
    ) -> list[tuple[int, int, _Loc]]:
        """`entries` plus the messages of every chunk: from its Message Index where that is complete, else by
        decompressing it. A chunk that does not decode ends the readable file there: it and every later chunk
        (and their messages) are dropped."""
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
        return entries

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

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # --- what is in the file --------------------------------------------------------------------------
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
    def chunk_offsets(self) -> list[int]:
        """File offset of every readable chunk, in file order."""
        return [c.offset for c in self._chunks]

    def log_times(self, topic: str) -> np.ndarray:
        """Sorted log times (ns) of the readable messages of `topic` (empty for an unknown topic)."""
        return np.array(sorted(self._index.get(topic, {})), np.int64)

    def channel(self, topic: str) -> Channel | None:
        """The channel record of `topic` (the first, if several channels share it)."""
        return next((c for c in self.channels.values() if c.topic == topic), None)

    def schema_of(self, topic: str) -> Schema | None:
        ch = self.channel(topic)
        return self.schemas.get(ch.schema_id) if ch is not None else None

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

    def raw(self, topic: str, log_time: int) -> bytes | None:
        """The message data of `topic` at `log_time` as stored (any encoding), or None when there is none."""
        loc = self._index.get(topic, {}).get(int(log_time))
        return None if loc is None else self._raw(loc)[4]

    def message(self, topic: str, log_time: int) -> dict[str, Any] | None:
        """The JSON-encoded message of `topic` at `log_time`, decoded, or None when there is none."""
        data = self.raw(topic, log_time)
        return None if data is None else json.loads(data)

    def iter_topic(self, topic: str, log_times: Collection[int] | None = None) -> Iterator[tuple[int, bytes]]:
        """(log_time, data) of `topic`'s messages (those at `log_times`, when given) in file order, so each
        chunk is decompressed once however many of its messages are read."""
        wanted = self._index.get(topic, {})
        locs = sorted((self._file_order(loc), lt) for lt, loc in wanted.items()
                      if log_times is None or lt in log_times)
        for _, lt in locs:
            yield lt, self._raw(wanted[lt])[4]

    def iter_raw(self) -> Iterator[tuple[str, int, int, int, bytes]]:
        """(topic, log_time, publish_time, sequence, data) of every indexed message, in file order."""
        locs = sorted(((loc, topic) for topic, by_time in self._index.items() for loc in by_time.values()),
                      key=lambda lt: self._file_order(lt[0]))
        for loc, topic in locs:
            _, seq, lt, pub, data = self._raw(loc)
            yield topic, lt, pub, seq, data

    def _file_order(self, loc: _Loc) -> tuple[int, int]:
        return (loc.offset, 0) if loc.chunk < 0 else (self._chunks[loc.chunk].offset, loc.offset)
