"""The episode catalog (`obeyed episodes list`) and the file check / crash recovery (`obeyed episodes check`).

Listing reads only each file's summary and metadata (statistics give the frame count), so a folder of
long episodes lists in milliseconds; only crashed files, which have no summary, are scanned. Checking
validates what Foxglove needs (exact schema names, Foxglove's schema text, JSON fields against the
schema, images that decode) and that the per-step channels agree on the number of frames. Recovery
copies the complete steps of a crashed ".part" into a new, finished file next to it (temp file + rename)
and leaves the original as it was.
"""

from __future__ import annotations

import contextlib
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import Writer

from obeyed_core.atomic import OutsideFolderError, contained
from obeyed_core.episode.meta import EpisodeMeta
from obeyed_core.record import foxglove as fg
from obeyed_core.record.mcap_index import MAGIC
from obeyed_core.record.reader import CorruptEpisode, EpisodeReader, metadata_values
from obeyed_core.record.writer import (
    DEFAULT_CHUNK_SIZE,
    GROUNDING_TOPICS,
    PART_SUFFIX,
    STEP_TOPIC,
    STEP_TOPICS,
    TOPIC_SCHEMAS,
    is_recording,
    metadata_record,
    pick_compression,
    series_record,
)
from obeyed_core.types import VIEWS

#: "recording": a ".part" a recorder is still writing (it holds a lock on it); never recovered.
Status = Literal["ok", "crashed", "corrupt", "recording"]
#: What a damaged or foreign file raises while its summary or index is read.
READ_ERRORS: tuple[type[BaseException], ...] = (McapError, ValueError, EOFError, struct.error, zlib.error)
#: The same, and what the file system raises on the way.
_OPEN_ERRORS: tuple[type[BaseException], ...] = (*READ_ERRORS, OSError)
_CHECK_ERRORS: tuple[type[BaseException], ...] = (CorruptEpisode, *_OPEN_ERRORS)
#: Channels every recorded step has.
CORE_TOPICS: tuple[str, ...] = (
    *(f"/{v}/{k}" for v in VIEWS for k in ("rgb", "calibration")), "/tf", "/instruction", STEP_TOPIC,
)  # fmt: skip
#: Channels a camera either gives at every step or never.
ALL_OR_NONE_TOPICS: tuple[str, ...] = tuple(f"/{v}/{k}" for v in VIEWS for k in ("depth", "seg"))


def episode_name(path: Path) -> str:
    name = path.name
    if name.endswith(PART_SUFFIX):
        name = name[: -len(PART_SUFFIX)]
    return name[: -len(".mcap")] if name.endswith(".mcap") else name


@dataclass
class EpisodeSummary:
    """One row of the catalog."""

    path: Path
    name: str
    status: Status
    scenario: str | None = None
    protocol: str | None = None
    k: int | None = None
    seed: int | None = None
    policy: str | None = None
    frames: int = 0
    duration_s: float = 0.0
    outcome: dict[str, Any] | None = None
    size_mb: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)
    error: str = ""


def _summary_row(path: Path, status: Status, meta: dict[str, Any], **kw: Any) -> EpisodeSummary:
    m = EpisodeMeta.from_dict(meta)  # old recordings' field names read the same
    scenario = meta.get("scenario")
    return EpisodeSummary(
        path=path, name=episode_name(path), status=status, scenario=scenario if isinstance(scenario, str) else None,
        protocol=m.protocol or None, k=m.k, seed=m.seed, policy=m.policy or None,
        size_mb=path.stat().st_size / 1e6, meta=meta, **kw,
    )  # fmt: skip


def _ends_finished(path: Path) -> bool:
    """The file ends with the MCAP magic: it claims to be a finished recording."""
    with open(path, "rb") as f:
        size = f.seek(0, os.SEEK_END)
        f.seek(max(0, size - len(MAGIC)))
        return size >= 2 * len(MAGIC) and f.read() == MAGIC


def _row_from_summary(path: Path) -> EpisodeSummary | None:
    """The catalog row from the file's summary (no message read); None when it has no usable summary."""
    if not _ends_finished(path):
        return None  # unfinished: do not parse its tail as a summary
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return None
        md = {m.name: metadata_values(dict(m.metadata)) for m in reader.iter_metadata()}
        stats = summary.statistics
        step_ids = [c.id for c in summary.channels.values() if c.topic == STEP_TOPIC]
        frames = sum(stats.channel_message_counts.get(i, 0) for i in step_ids)
        duration = (stats.message_end_time - stats.message_start_time) * 1e-9 if frames > 1 else 0.0
        return _summary_row(path, "ok", md.get("episode", {}), frames=frames, duration_s=duration,
                            outcome=md.get("outcome"))


def summarize_episode(path: str | Path) -> EpisodeSummary:
    """Catalog row of one file, from its summary when it has one, checked by opening the file's index
    (message indexes only, never an image): a file that does not open, or that ends like a finished
    recording but whose summary does not read, is "corrupt" with the reason in `error`. (A flipped bit
    inside a chunk's data only shows when that chunk is read: the frame routes answer it with a 422.)"""
    path = Path(path)
    try:
        row = _row_from_summary(path)
    except _OPEN_ERRORS:
        row = None  # no usable summary: scan below
    try:
        with EpisodeReader(path) as ep:
            if row is not None and ep.status == "ok":
                return row
            if ep.status != "ok" and _ends_finished(path) and not path.name.endswith(PART_SUFFIX):
                reason = "; ".join(ep.problems) or "the file ends like a finished recording but has no footer"
                return _summary_row(path, "corrupt", ep.meta, error=f"damaged finished recording: {reason}")
            status: Status = "ok" if ep.status == "ok" else "recording" if is_recording(path) else "crashed"
            return _summary_row(path, status, ep.meta, frames=len(ep),
                                duration_s=ep.duration_s, outcome=ep.outcome, error="; ".join(ep.problems))
    except _OPEN_ERRORS as e:
        return _summary_row(path, "corrupt", {}, error=f"{type(e).__name__}: {e}")


def list_episodes(directory: str | Path) -> list[EpisodeSummary]:
    """Every "*.mcap" and crashed "*.mcap.part" in `directory`, by name.

    A ".part" whose finished or recovered ".mcap" sits next to it is not listed twice: the ".mcap" is
    the episode (recovery never deletes the ".part", see check_episode).
    """
    d = Path(directory)
    if not d.is_dir():
        raise NotADirectoryError(f"{d} is not a folder")
    files = sorted(d.glob("*.mcap"))
    finished = {p.name for p in files}
    parts = [p for p in sorted(d.glob(f"*.mcap{PART_SUFFIX}")) if p.name[: -len(PART_SUFFIX)] not in finished]
    return sorted((_summarize_contained(p, d) for p in files + parts), key=lambda s: (s.name, s.path.name))


def _summarize_contained(path: Path, folder: Path) -> EpisodeSummary:
    """A file linked from outside the folder is listed as corrupt, never opened."""
    try:
        contained(path, folder)
    except OutsideFolderError as e:
        return EpisodeSummary(path=path, name=episode_name(path), status="corrupt", error=str(e))
    return summarize_episode(path)


# --- check / recover ----------------------------------------------------------------------------------
@dataclass
class CheckReport:
    """What `check_episode` found. `ok` = no problems (a crashed file is never ok until recovered)."""

    path: Path
    ok: bool
    status: Status
    frames: int = 0
    counts: dict[str, int] = field(default_factory=dict)  # complete-step messages per channel
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    problems: list[str] = field(default_factory=list)
    recovered_path: Path | None = None
    recovered: CheckReport | None = None

    def text(self) -> str:
        lines = [f"{self.path}: {self.status}, {self.frames} frames, {'OK' if self.ok else 'PROBLEMS'}"]
        for topic in sorted(self.schemas):
            lines.append(f"  {topic:<22} {self.schemas[topic]:<28} {self.counts.get(topic, 0):>6}")
        lines += [f"  problem: {p}" for p in self.problems]
        if self.recovered_path is not None:
            lines.append(f"recovered -> {self.recovered_path}")
            if self.recovered is not None:
                lines.append(self.recovered.text())
        return "\n".join(lines)


def _check_message(topic: str, name: str, msg: dict[str, Any]) -> list[str]:
    problems = [f"{topic}: {p}" for p in fg.validate(msg, fg.schema(name))[:5]]
    if problems:
        return problems
    try:
        if name == fg.COMPRESSED_IMAGE:
            img = fg.decode_compressed_image(msg)
            if msg["format"] not in ("jpeg", "png", "webp"):
                problems.append(f"{topic}: format {msg['format']!r}")
            if img.ndim != 3:
                problems.append(f"{topic}: expected a colour image, got shape {img.shape}")
        elif name == fg.RAW_IMAGE:
            fg.decode_raw_image(msg)
            if msg["encoding"] != "16UC1":
                problems.append(f"{topic}: encoding {msg['encoding']!r}, expected 16UC1")
        elif name == fg.PROPOSALS:
            fg.proposals_from_message(msg)
    except (ValueError, KeyError, TypeError) as e:
        problems.append(f"{topic}: does not decode: {e}")
    return problems


def _check_reader(ep: EpisodeReader) -> tuple[list[str], dict[str, str]]:
    problems: list[str] = []
    topics = ep.topics
    for ch in ep.channels.values():
        sch = ep.schemas.get(ch.schema_id)
        expected = TOPIC_SCHEMAS.get(ch.topic)
        if sch is None:
            problems.append(f"{ch.topic}: no schema")
            continue
        if expected is None:
            problems.append(f"{ch.topic}: unexpected topic (schema {sch.name})")
        elif sch.name != expected:
            problems.append(f"{ch.topic}: schema {sch.name!r}, expected {expected!r}")
        if ch.message_encoding != fg.MESSAGE_ENCODING or sch.encoding != fg.SCHEMA_ENCODING:
            problems.append(f"{ch.topic}: encoding {ch.message_encoding}/{sch.encoding}, expected json/jsonschema")
        if sch.name in fg.FOXGLOVE_SCHEMAS + fg.OBEYED_SCHEMAS and bytes(sch.data) != fg.schema_bytes(sch.name):
            problems.append(f"{ch.topic}: schema text of {sch.name} differs from the embedded one")
        times = ep.log_times(ch.topic)
        if not len(times) or sch.name not in fg.FOXGLOVE_SCHEMAS + fg.OBEYED_SCHEMAS:
            continue
        try:
            msg = ep.message(ch.topic, int(times[0]))
        except (ValueError, McapError) as e:
            problems.append(f"{ch.topic}: first message does not decode: {e}")
            continue
        problems += _check_message(ch.topic, sch.name, msg or {})

    problems += ep.verify_chunks()
    if ep.duplicates:
        problems.append(f"several messages at one step: {ep.duplicates}")
    n, counts, raw = len(ep), ep.counts, ep.message_counts
    if n == 0:
        problems.append("no complete step")
    for topic in CORE_TOPICS:
        if counts.get(topic, 0) != n:
            problems.append(f"{topic}: {counts.get(topic, 0)} frames, expected {n}")
    for topic in ALL_OR_NONE_TOPICS:
        if counts.get(topic, 0) not in (0, n):
            problems.append(f"{topic}: {counts[topic]} frames, expected 0 or {n}")
    grounding = {t: counts.get(t, 0) for t in GROUNDING_TOPICS}
    if len(set(grounding.values())) > 1:
        problems.append(f"grounding channels disagree: {grounding}")
    if ep.status == "ok":
        stray = {t: raw.get(t, 0) - counts.get(t, 0) for t in STEP_TOPICS if raw.get(t, 0) != counts.get(t, 0)}
        if stray:
            problems.append(f"messages outside any step: {stray}")
    return problems, topics


def _recovery_target(path: Path) -> Path:
    base = path.with_name(episode_name(path) + ".mcap")
    if path.name.endswith(PART_SUFFIX) and not base.exists():
        return base
    for i in range(1, 1000):
        cand = path.with_name(f"{episode_name(path)}.recovered{'' if i == 1 else f'-{i}'}.mcap")
        if not cand.exists():
            return cand
    raise FileExistsError(f"no free name to recover {path} to")


def recover_episode(ep: EpisodeReader, target: Path) -> Path:
    """Copy the complete steps of `ep` into a finished file at `target` (atomically)."""
    tmp = target.with_name(target.name + ".tmp")
    last = int(ep.step_times[-1]) if len(ep) else -1
    steps = set(ep.step_times.tolist())
    kept = dropped = 0
    with open(tmp, "wb") as f:
        w = Writer(f, chunk_size=DEFAULT_CHUNK_SIZE, compression=pick_compression("auto"))
        w.start(profile="", library="obeyed-studio recovery")
        for name in ("episode", *(k for k in ep.metadata if k not in ("episode", "outcome", "recovery", "series"))):
            if name in ep.metadata:
                w.add_metadata(name, ep.metadata[name])
        schema_ids = {sid: w.register_schema(s.name, s.encoding, bytes(s.data)) for sid, s in ep.schemas.items()}
        channel_ids = {ch.topic: w.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                                                    dict(ch.metadata)) for ch in ep.channels.values()}
        for topic, log_time, publish_time, seq, data in ep.iter_raw():
            keep = log_time in steps if topic in STEP_TOPICS else log_time <= last
            if keep and topic in channel_ids:
                w.add_message(channel_ids[topic], log_time=log_time, data=data, publish_time=publish_time,
                              sequence=seq)
                kept += 1
            else:
                dropped += 1
        outcome = ep.outcome if ep.outcome is not None else {
            "success": False, "abstained": False, "steps": len(ep), "reason": "recovered after a crash",
        }  # fmt: skip
        w.add_metadata("outcome", metadata_record({**outcome, "recovered": True}))
        t, q = ep.joint_series(decode=True)
        ta, a = ep.action_series(decode=True)
        w.add_metadata("series", series_record({
            "t": t.tolist(), "q": q.tolist(), "action_t": ta.tolist(), "action": a.tolist(),
        }))  # fmt: skip
        w.add_metadata("recovery", metadata_record({
            "source": ep.path.name, "steps": len(ep), "messages": kept, "dropped_messages": dropped,
            "problems": ep.problems,
        }))  # fmt: skip
        w.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, target)
    return target


def check_episode(path: str | Path, *, recover: bool = False) -> CheckReport:
    """Validate one episode file; with `recover`, turn a crashed one into a new finished file."""
    path = Path(path)
    try:
        ep = EpisodeReader(path)
    except _CHECK_ERRORS as e:
        return CheckReport(path=path, ok=False, status="corrupt", problems=[f"{type(e).__name__}: {e}"])
    with ep:
        problems, topics = _check_reader(ep)
        status: Status = "ok" if ep.status == "ok" else "recording" if is_recording(path) else "crashed"
        if status == "recording":
            problems.insert(0, f"still being recorded; {len(ep)} complete steps so far")
        elif status == "crashed":
            problems.insert(0, f"no summary: the recording did not finish; {len(ep)} complete steps readable"
                               + (f" ({'; '.join(ep.problems)})" if ep.problems else ""))
        report = CheckReport(path=path, ok=not problems, status=status, frames=len(ep), counts=ep.counts,
                             schemas=topics, problems=problems)
        if recover and status == "crashed" and len(ep):
            target = _recovery_target(path)
            try:
                report.recovered_path = recover_episode(ep, target)
            finally:
                with contextlib.suppress(FileNotFoundError):
                    target.with_name(target.name + ".tmp").unlink()
    if report.recovered_path is not None:
        report.recovered = check_episode(report.recovered_path)
    return report
