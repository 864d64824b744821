"""LeRobot v2.1 export of recorded episodes: the files lerobot 0.3.x writes, read back with pyarrow and PyAV.

Episodes are recorded with EpisodeRecorder from synthetic sim-like frames (ground-truth seg), grounded by the
real PerceptionGrounder (sim segmenter, sim oracle), so the export sees what a sim demo gives it.
"""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from obeyed_core.export import lerobot as lr
from obeyed_core.export.lerobot import export_lerobot
from obeyed_core.export.lerobot_video import AUTO_CODECS
from obeyed_core.pipeline import PerceptionGrounder
from obeyed_core.record import EpisodeReader, EpisodeRecorder, check_episode
from obeyed_core.types import CameraFrame, Observation, SegInfo

H, W = 96, 128  # even sizes: yuv420p video
FPS = 10
TASK_CAN = "put the red can in the grey bin"
TASK_BOX = "put the blue box in the grey bin"


def _frame(i: int, view: str, target: str) -> CameraFrame:
    """A tabletop-like view: robot arm (id 1), the target (id 2) sliding right, the bin (id 3)."""
    rgb = np.full((H, W, 3), 40, np.uint8)
    seg = np.zeros((H, W), np.int32)
    depth = np.full((H, W), 1.2, np.float32)
    x = (20 if view == "base" else 8) + 2 * i
    colour = (200, 30, 30) if "red" in target else (30, 30, 200)
    seg[30:60, x:x + 20], rgb[30:60, x:x + 20], depth[30:60, x:x + 20] = 2, colour, 1.0
    seg[50:90, 80:120], rgb[50:90, 80:120], depth[50:90, 80:120] = 3, (128, 128, 128), 1.1
    seg[0:20, 0:40], rgb[0:20, 0:40], depth[0:20, 0:40] = 1, (230, 230, 230), 0.6
    ids = {1: SegInfo("ur10e", "robot_arm"), 2: SegInfo(target, "object"), 3: SegInfo("grey bin", "bin")}
    K = np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])
    return CameraFrame(rgb=rgb, K=K, T_world_cam=np.eye(4), depth=depth, seg=seg, seg_ids=ids, stamp=i / FPS)


def _q(i: int) -> np.ndarray:
    return np.r_[np.linspace(-1.0, 1.0, 6) + 0.02 * i, float(i >= 4)]


def record(path: Path, steps: int, task: str, *, grounded: bool = True, finish: bool = True,
           final_without_action: bool = False, chunk_size: int = 2 * 1024 * 1024) -> None:
    target = "red can" if "can" in task else "blue box"
    grounder = PerceptionGrounder(segmenter="sim", vlm="oracle", depth="sim")
    session = grounder.begin(task)
    rec = EpisodeRecorder(path, {"scenario": "synthetic", "seed": 0, "instruction": task}, chunk_size=chunk_size)
    for i in range(steps):
        obs = Observation(_frame(i, "base", target), _frame(i, "wrist", target), q=_q(i), instruction=task,
                          stamp=i / FPS)
        g = session.step(obs) if grounded else None
        last = final_without_action and i == steps - 1
        rec.add_step(i / FPS, obs, g, None if last else _q(i) + 0.05)
    grounder.close()
    if finish:
        rec.finish({"success": True, "abstained": False, "reason": ""})


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("episodes")
    record(d / "ep_a.mcap", 12, TASK_CAN, final_without_action=True)  # 11 exported steps
    record(d / "ep_b.mcap", 7, TASK_BOX)
    record(d / "ep_c.mcap", 5, TASK_CAN, grounded=False)  # raw only
    record(d / "ep_d.mcap", 4, TASK_CAN, finish=False)  # a crash: stays ep_d.mcap.part
    return d


@pytest.fixture(scope="module")
def exported(episodes: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, lr.LerobotReport]:
    out = tmp_path_factory.mktemp("ds") / "obeyed"
    return out, export_lerobot(episodes, out, progress=False)


def _jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_layout_and_info(exported: tuple[Path, lr.LerobotReport]) -> None:
    out, report = exported
    assert not Path(str(out) + ".tmp").exists()
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v2.1"
    assert info["robot_type"] == "ur10e"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, 11 + 7, 2)
    assert info["total_videos"] == 2 * 2 and info["total_chunks"] == 1 and info["chunks_size"] == 1000
    assert info["fps"] == FPS and info["splits"] == {"train": "0:2"}
    assert info["data_path"] == "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    assert info["video_path"] == "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
    feats = info["features"]
    assert list(feats) == ["observation.state", "action", "observation.images.base", "observation.images.wrist",
                           "timestamp", "frame_index", "episode_index", "index", "task_index"]
    for key in ("observation.state", "action"):
        assert feats[key]["dtype"] == "float32" and feats[key]["shape"] == [7] and len(feats[key]["names"]) == 7
    for key in ("observation.images.base", "observation.images.wrist"):
        ft = feats[key]
        assert ft["dtype"] == "video" and ft["shape"] == [H, W, 3] and ft["names"] == ["height", "width", "channels"]
        assert ft["info"] == {"video.height": H, "video.width": W, "video.codec": report.codec,
                              "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": FPS,
                              "video.channels": 3, "has_audio": False}
    assert feats["timestamp"] == {"dtype": "float32", "shape": [1], "names": None}
    for key in ("frame_index", "episode_index", "index", "task_index"):
        assert feats[key] == {"dtype": "int64", "shape": [1], "names": None}
    assert _jsonl(out / "meta/tasks.jsonl") == [{"task_index": 0, "task": TASK_CAN}, {"task_index": 1, "task": TASK_BOX}]
    assert _jsonl(out / "meta/episodes.jsonl") == [
        {"episode_index": 0, "tasks": [TASK_CAN], "length": 11}, {"episode_index": 1, "tasks": [TASK_BOX], "length": 7}]
    for e in range(2):
        assert (out / f"data/chunk-000/episode_{e:06d}.parquet").is_file()
        for key in ("observation.images.base", "observation.images.wrist"):
            assert (out / f"videos/chunk-000/{key}/episode_{e:06d}.mp4").is_file()
    prov = json.loads((out / "meta/obeyed_export.json").read_text())
    assert [e["source"] for e in prov["episodes"]] == ["ep_a.mcap", "ep_b.mcap"]
    assert {e["grounding"] for e in prov["episodes"]} == {"sim oracle"}


def test_skips_crashed_and_ungrounded(exported: tuple[Path, lr.LerobotReport]) -> None:
    _, report = exported
    reasons = {s.path.name: s.reason for s in report.skipped}
    assert set(reasons) == {"ep_c.mcap", "ep_d.mcap.part"}
    assert "ground-episodes" in reasons["ep_c.mcap"]
    assert "recover" in reasons["ep_d.mcap.part"]
    assert [e.dropped_trailing for e in report.episodes] == [1, 0]


def test_parquet_schema_rows_and_values(exported: tuple[Path, lr.LerobotReport], episodes: Path) -> None:
    out, _ = exported
    vec = pa.list_(pa.float32(), 7)
    expected = pa.schema([("observation.state", vec), ("action", vec), ("timestamp", pa.float32()),
                          ("frame_index", pa.int64()), ("episode_index", pa.int64()), ("index", pa.int64()),
                          ("task_index", pa.int64())])
    start = 0
    for e, (name, length, task_index) in enumerate([("ep_a.mcap", 11, 0), ("ep_b.mcap", 7, 1)]):
        table = pq.read_table(out / f"data/chunk-000/episode_{e:06d}.parquet")
        assert table.schema.remove_metadata() == expected
        hf = json.loads(table.schema.metadata[b"huggingface"])["info"]["features"]
        assert hf["observation.state"] == {"feature": {"dtype": "float32", "_type": "Value"}, "length": 7,
                                           "_type": "Sequence"}
        assert table.num_rows == length
        cols = table.to_pydict()
        assert cols["frame_index"] == list(range(length))
        assert cols["index"] == list(range(start, start + length))
        assert set(cols["episode_index"]) == {e} and set(cols["task_index"]) == {task_index}
        # lerobot's check_timestamps_sync: consecutive timestamps 1/fps apart within 1e-4 s
        ts = np.asarray(cols["timestamp"], np.float64)
        assert np.abs(np.diff(ts) - 1 / FPS).max() <= 1e-4 and ts[0] == 0.0
        np.testing.assert_array_equal(ts, (np.arange(length) / FPS).astype(np.float32))  # as lerobot's add_frame
        with EpisodeReader(episodes / name) as ep:
            _, q = ep.joint_series()
            _, act = ep.action_series()
        np.testing.assert_array_equal(np.asarray(cols["observation.state"], np.float32), q[:length].astype(np.float32))
        np.testing.assert_array_equal(np.asarray(cols["action"], np.float32), act[:length].astype(np.float32))
        start += length


def test_videos_decode_to_every_frame(exported: tuple[Path, lr.LerobotReport], episodes: Path) -> None:
    out, report = exported
    for e, (name, length) in enumerate([("ep_a.mcap", 11), ("ep_b.mcap", 7)]):
        with EpisodeReader(episodes / name) as ep:
            recorded = {v: [ep.frame(i, include=("grounded",)).view(v).grounded for i in range(length)]
                        for v in ("base", "wrist")}
        for view in ("base", "wrist"):
            with av.open(str(out / f"videos/chunk-000/observation.images.{view}/episode_{e:06d}.mp4")) as f:
                stream = f.streams.video[0]
                assert stream.codec_context.name == report.encoder or stream.codec.canonical_name == report.codec
                frames = list(f.decode(video=0))
            assert len(frames) == length
            assert [round(float(fr.time), 6) for fr in frames] == [round(i / FPS, 6) for i in range(length)]
            for fr, src in zip(frames, recorded[view], strict=True):
                img = fr.to_ndarray(format="rgb24")
                assert img.shape == (H, W, 3)
                assert np.abs(img.astype(int) - src.astype(int)).mean() < 4.0  # lossy codec, same picture


def test_episode_stats_as_lerobot_checks_them(exported: tuple[Path, lr.LerobotReport], episodes: Path) -> None:
    out, _ = exported
    rows = _jsonl(out / "meta/episodes_stats.jsonl")
    assert [r["episode_index"] for r in rows] == [0, 1]
    info = json.loads((out / "meta/info.json").read_text())
    for row, (name, length) in zip(rows, [("ep_a.mcap", 11), ("ep_b.mcap", 7)], strict=True):
        stats = row["stats"]
        assert set(stats) == set(info["features"])
        for key, st in stats.items():
            assert set(st) == {"min", "max", "mean", "std", "count"}
            arrays = {k: np.asarray(v) for k, v in st.items()}
            # lerobot's aggregate_stats shape rules (_assert_type_and_shape)
            assert all(a.ndim >= 1 for a in arrays.values())
            assert arrays["count"].shape == (1,) and arrays["count"][0] == length
            if "image" in key:
                for k in ("min", "max", "mean", "std"):
                    assert arrays[k].shape == (3, 1, 1)
                assert (arrays["min"] >= 0).all() and (arrays["max"] <= 1).all()
                assert (arrays["min"] <= arrays["mean"]).all() and (arrays["mean"] <= arrays["max"]).all()
                assert arrays["max"].max() > arrays["min"].min()  # grounded views are not blank
        with EpisodeReader(episodes / name) as ep:
            _, q = ep.joint_series()
            view = np.stack([ep.frame(i, include=("grounded",)).base.grounded for i in range(length)])
        q = q[:length].astype(np.float32)
        np.testing.assert_allclose(stats["observation.state"]["mean"], q.mean(0), rtol=1e-6)
        np.testing.assert_allclose(stats["observation.state"]["std"], q.std(0), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(np.asarray(stats["observation.images.base"]["mean"]).ravel(),
                                   view.reshape(-1, 3).mean(0) / 255.0, rtol=1e-9)
        assert stats["frame_index"]["max"] == [length - 1] and stats["timestamp"]["min"] == [0.0]


def test_lerobot_sampling_helpers() -> None:
    assert lr.sample_indices(5) == [0, 1, 2, 3, 4]
    idx = lr.sample_indices(1000)
    assert len(idx) == 177 and idx[0] == 0 and idx[-1] == 999  # lerobot's docstring: 1000 frames -> 177
    img = np.zeros((3, 540, 720), np.uint8)
    assert lr.auto_downsample_height_width(img).shape == (3, 135, 180)  # stride int(720 / 150) = 4
    assert lr.auto_downsample_height_width(np.zeros((3, 96, 128), np.uint8)).shape == (3, 96, 128)


def test_raw_and_both_views(episodes: Path, tmp_path: Path) -> None:
    raw = export_lerobot(episodes, tmp_path / "raw", views="raw", progress=False)
    assert raw.video_keys == ["observation.images.base_rgb", "observation.images.wrist_rgb"]
    assert [e.source.name for e in raw.episodes] == ["ep_a.mcap", "ep_b.mcap", "ep_c.mcap"]
    assert [s.path.name for s in raw.skipped] == ["ep_d.mcap.part"]
    info = json.loads((tmp_path / "raw/meta/info.json").read_text())
    assert info["total_frames"] == 11 + 7 + 5 and info["total_videos"] == 3 * 2
    both = export_lerobot(episodes, tmp_path / "both", views="both", video_codec="h264", progress=False)
    assert both.video_keys == [*lr.GROUNDED_KEYS, *lr.RAW_KEYS] and both.codec == "h264"
    info = json.loads((tmp_path / "both/meta/info.json").read_text())
    assert {info["features"][k]["info"]["video.codec"] for k in both.video_keys} == {"h264"}
    assert info["total_videos"] == 2 * 4


def test_recovered_episodes_are_exported_and_flagged(tmp_path: Path) -> None:
    d = tmp_path / "eps"
    record(d / "crash.mcap", 6, TASK_CAN, finish=False, chunk_size=1)  # every step on disk, no summary
    report = check_episode(d / "crash.mcap.part", recover=True)
    assert report.recovered_path == d / "crash.mcap" and report.recovered is not None and report.recovered.ok
    out = export_lerobot(d, tmp_path / "ds", progress=False)
    assert out.recovered == [d / "crash.mcap"] and out.skipped == []  # the .part is listed once, as its recovery
    assert out.total_frames == 6


def test_refuses_to_overwrite_and_replaces_atomically(episodes: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    out.mkdir()  # an empty folder may be written into
    export_lerobot(episodes, out, progress=False)
    before = (out / "meta/info.json").read_text()
    with pytest.raises(FileExistsError, match="overwrite"):
        export_lerobot(episodes, out, views="raw", progress=False)
    assert (out / "meta/info.json").read_text() == before
    export_lerobot(episodes, out, views="raw", overwrite=True, progress=False)
    assert json.loads((out / "meta/info.json").read_text())["total_episodes"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no .tmp / .old left behind


def test_a_failed_export_leaves_nothing(episodes: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = lr._write_episode
    calls = []

    def failing(*args: object, **kwargs: object) -> dict:
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(lr, "_write_episode", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        export_lerobot(episodes, tmp_path / "ds", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_nothing_to_export_is_an_error(tmp_path: Path) -> None:
    d = tmp_path / "eps"
    record(d / "only_raw.mcap", 3, TASK_CAN, grounded=False)
    with pytest.raises(ValueError, match="nothing to export"):
        export_lerobot(d, tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists() and not (tmp_path / "ds.tmp").exists()


def test_encoder_choice() -> None:
    assert lr.pick_encoder("auto") in AUTO_CODECS
    assert lr.pick_encoder("h264") == "libx264"
    with pytest.raises(RuntimeError, match="no usable video encoder"):
        lr.pick_encoder("no-such-codec")
    with pytest.raises(ValueError, match="views"):
        lr.image_keys("depth")  # type: ignore[arg-type]


def test_a_damaged_or_foreign_file_is_skipped_and_reported(episodes: Path, tmp_path: Path,
                                                          caplog: pytest.LogCaptureFixture) -> None:
    from obeyed_core.record import EpisodeReader

    eps = tmp_path / "eps"
    eps.mkdir()
    data = (episodes / "ep_b.mcap").read_bytes()
    (eps / "ep_b.mcap").write_bytes(data)
    with EpisodeReader(eps / "ep_b.mcap") as ep:
        at = ep.chunk_offsets[0] + 300
    bad = bytearray(data)
    bad[at] ^= 0xFF
    (eps / "ep_bad.mcap").write_bytes(bytes(bad))
    (eps / "foreign.mcap").write_bytes(b"PK\x03\x04 not a recording" * 30)
    rep = export_lerobot(eps, tmp_path / "ds", progress=False)
    assert [e.source.name for e in rep.episodes] == ["ep_b.mcap"]
    assert {s.path.name for s in rep.skipped} == {"ep_bad.mcap", "foreign.mcap"}
    assert "chunk" in next(s.reason for s in rep.skipped if s.path.name == "ep_bad.mcap")
