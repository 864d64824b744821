"""A recording cut off by SIGKILL stays readable up to its last flushed chunk, and `check --recover` turns
it into a valid file without touching the original; so does a file cut at any byte."""

from __future__ import annotations

import hashlib
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import synthetic_episode as synth
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader

from obeyed_core.record import EpisodeReader, check_episode, list_episodes
from obeyed_core.record.catalog import summarize_episode
from obeyed_core.record.writer import part_path

#: The child records steps until it is killed, printing "<steps> <file size>" after each one.
CHILD = textwrap.dedent("""
    import importlib.util, os, sys, time
    spec = importlib.util.spec_from_file_location("synth", sys.argv[1])
    synth = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(synth)
    from obeyed_core.record import EpisodeRecorder
    rec = EpisodeRecorder(sys.argv[2], synth.META, chunk_size=64 * 1024)
    steps = [synth.synthetic_step(i) for i in range(4)]
    for i in range(100000):
        obs, g = steps[i % 4]
        rec.add_step(0.1 * i, obs, g, obs.q)
        print(i + 1, os.path.getsize(rec.part_path), flush=True)
        time.sleep(0.005)
""")


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_sigkill_mid_episode_then_recover(tmp_path: Path) -> None:
    final = tmp_path / "ep.mcap"
    child = subprocess.Popen([sys.executable, "-c", CHILD, synth.__file__,
                              str(final)], stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    sizes: list[int] = []
    deadline = time.monotonic() + 30
    try:
        while len(sizes) < 12 and time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            sizes.append(int(line.split()[1]))
        live = summarize_episode(part_path(final))
        assert live.status == "recording" and live.frames >= 1
        live_check = check_episode(part_path(final), recover=True)
        assert live_check.status == "recording" and live_check.recovered_path is None
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    assert len(sizes) >= 12, "the recorder did not get going"
    printed = len(sizes) + len(child.stdout.read().split("\n")) - 1  # steps the child finished before dying
    # A step after which the file had grown was followed by a chunk flush that held every earlier step.
    flushed = max(i for i in range(1, len(sizes)) if sizes[i] > sizes[i - 1])
    part = part_path(final)
    assert part.exists() and not final.exists()
    before = _sha(part)

    with EpisodeReader(part) as ep:
        assert ep.status == "crashed" and ep.outcome is None
        assert flushed <= len(ep) <= printed + 1  # + the step it may have been printing
        assert ep.meta["scenario"] == "distractors"  # "episode" metadata is written before any frame
        assert set(ep.counts[t] for t in ("/base/rgb", "/wrist/depth", "/tf", "/grounding")) == {len(ep)}
        frames = [ep.frame(i) for i in range(len(ep))]
        q_crashed = ep.joint_series()[1]
    for i, fr in enumerate(frames):
        obs, _ = synth.synthetic_step(i % 4)
        assert np.allclose(fr.q, obs.q) and fr.base.rgb is not None and fr.wrist.proposals is not None

    # The plain mcap reader gets them too, streaming (a file without footer has no summary to seek by).
    streamed = 0
    with open(part, "rb") as f, pytest.raises(McapError):
        for _, channel, _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            streamed += channel.topic == "/joint_states"
    assert streamed >= flushed

    row = summarize_episode(part)
    assert (row.status, row.name, row.frames, row.outcome) == ("crashed", "ep", len(frames), None)
    assert [(r.name, r.status) for r in list_episodes(tmp_path)] == [("ep", "crashed")]

    rep = check_episode(part)
    assert not rep.ok and rep.status == "crashed" and rep.recovered_path is None
    assert "did not finish" in rep.problems[0]

    rep = check_episode(part, recover=True)
    assert rep.recovered_path == final and rep.recovered is not None
    assert rep.recovered.ok, rep.recovered.problems
    assert rep.recovered.frames == len(frames)
    assert _sha(part) == before  # the original is left as it was
    assert not list(tmp_path.glob("*.tmp"))

    with EpisodeReader(final) as ep:
        assert ep.status == "ok" and len(ep) == len(frames)
        assert ep.outcome is not None and ep.outcome["recovered"] is True
        assert np.allclose(ep.joint_series()[1], q_crashed)
        assert np.array_equal(ep.frame(-1).wrist.seg, frames[-1].wrist.seg)
    rows = list_episodes(tmp_path)
    assert [(r.name, r.status, r.frames) for r in rows] == [("ep", "ok", len(frames))]
    # Recovering again does not overwrite the first recovery.
    again = check_episode(part, recover=True)
    assert again.recovered_path == tmp_path / "ep.recovered.mcap" and again.recovered is not None
    assert again.recovered.ok


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cut") / "ep.mcap"
    from obeyed_core.record import EpisodeRecorder

    with EpisodeRecorder(path, synth.META, chunk_size=48 * 1024) as rec:
        for i in range(10):
            obs, g = synth.synthetic_step(i)
            rec.add_step(0.1 * i, obs, g, obs.q)
        rec.finish({"success": True})
    return path


def test_a_file_cut_at_any_byte_reads_up_to_the_cut(tmp_path: Path, finished: Path) -> None:
    data = finished.read_bytes()
    with EpisodeReader(finished) as ref:
        n = len(ref)
        ref_q = ref.joint_series()[1]
    # Cut inside and right after chunks and inside their message-index groups, and at random bytes.
    records, pos = [], 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        records.append((op, pos, pos + 9 + length))
        pos += 9 + length
    chunk_cuts = {c for op, start, end in records[:25] if op in (6, 7) for c in (end, (start + end) // 2)}
    rng = np.random.default_rng(0)
    cuts = sorted(chunk_cuts | {int(c) for c in rng.integers(200, len(data) - 1, 6)} | {len(data) - 1})
    previous = -1
    for cut in cuts:
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        with EpisodeReader(p) as ep:
            assert ep.status == "crashed"
            assert previous <= len(ep) <= n  # more bytes never give fewer frames
            previous = len(ep)
            for i in range(len(ep)):
                assert np.allclose(ep.frame(i, include=["joint_states"]).q, ref_q[i])
                assert ep.frame(i, include=["rgb"]).wrist.rgb is not None
        rep = check_episode(p, recover=len(ep) > 0)
        if len(ep):
            assert rep.recovered is not None and rep.recovered.ok, rep.recovered.problems if rep.recovered else ""
    assert previous == n  # cutting only the footer loses no frame


def test_garbage_is_corrupt_not_an_exception(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(os.urandom(500))
    assert summarize_episode(p).status == "corrupt"
    rep = check_episode(p, recover=True)
    assert rep.status == "corrupt" and not rep.ok and rep.recovered_path is None


def test_check_finds_a_damaged_chunk(tmp_path: Path, finished: Path) -> None:
    data = bytearray(finished.read_bytes())
    with EpisodeReader(finished) as ep:
        middle = ep.chunk_offsets[len(ep.chunk_offsets) // 2]
    for i in range(middle + 200, middle + 260):
        data[i] ^= 0xFF
    p = tmp_path / "damaged.mcap"
    p.write_bytes(bytes(data))
    rep = check_episode(p)
    assert not rep.ok and any(f"at byte {middle}" in q for q in rep.problems), rep.problems
