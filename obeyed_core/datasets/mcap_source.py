"""An MCAP recording made by another tool (Foxglove, ROS 2 bags stored as MCAP) as one episode source.

Image topics it understands, by schema name:
  foxglove.CompressedImage, foxglove.RawImage           JSON-encoded (the Foxglove SDK's JSON channels)
  sensor_msgs/msg/CompressedImage, sensor_msgs/msg/Image   CDR (ROS 2, `ros2 bag record -s mcap`)
Calibration topics: foxglove.CameraCalibration and sensor_msgs/msg/CameraInfo (K of the one sharing
the longest topic prefix with the image topic, e.g. /camera/color/image_raw -> /camera/color/camera_info;
a topic sharing no prefix, another camera's, is never borrowed). Depth: a RawImage / Image topic named
"depth" or in 16UC1 (millimetres) / 32FC1 (metres), paired with a camera the same way. Joint state: sensor_msgs/msg/JointState, if present.

The base view's topic is the timeline: frame i is its i-th message, the other topics (wrist image, depth,
calibration, joint state) are taken at their message nearest in log time. The mapping (which topic is
which view) is guessed from topic names like a dataset's camera keys, shown, and saved beside the file
(`<file>.mcap.obeyed.json`); the recording is never written. Protobuf-encoded Foxglove channels are not
read (the Foxglove SDK writes JSON or protobuf; re-export as JSON or ROS 2).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core.datasets.calibration import Calibration
from obeyed_core.datasets.mapping import Mapping, Sidecar, guess_views, sidecar_path, validate_mapping
from obeyed_core.datasets.source import DatasetError, EpisodeSource
from obeyed_core.record import foxglove as fg
from obeyed_core.record.mcap_index import McapIndex
from obeyed_core.record.reader import EpisodeFrame, RecordedView, metadata_values
from obeyed_core.types import VIEWS, View

FOXGLOVE_IMAGES = ("foxglove.CompressedImage", "foxglove.RawImage")
ROS_IMAGES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
CALIBRATIONS = ("foxglove.CameraCalibration", "sensor_msgs/msg/CameraInfo")
JOINT_STATE = "sensor_msgs/msg/JointState"
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def _common(a: str, b: str) -> int:
    """Leading topic-path components `a` and `b` share ("/camera/color/x", "/camera/depth/y" -> 1)."""
    n = 0
    for x, y in zip(a.strip("/").split("/"), b.strip("/").split("/"), strict=False):
        if x != y:
            break
        n += 1
    return n


def _closest(topic: str, candidates: list[str]) -> str | None:
    """The candidate sharing the longest topic prefix with `topic` (at least one component), else None."""
    best = max(candidates, key=lambda c: _common(topic, c), default=None)
    return best if best is not None and _common(topic, best) > 0 else None


class McapRecording(EpisodeSource):
    """See the module docstring. `topics` = topic -> schema name; `image_topics`, `depth_topics`."""

    def __init__(self, path: str | Path, *, sidecar: str | Path | None = None) -> None:
        path = Path(path)
        if not path.is_file():
            raise DatasetError(f"{path} does not exist (give an .mcap file)")
        self._r = McapIndex(path)  # any MCAP, crashed ones too: topic -> log time -> where the message is
        try:
            self._decoders: dict[str, Any] = {}
            self.topics = self._r.topics
            cams = [t for t, s in self.topics.items() if s in FOXGLOVE_IMAGES + ROS_IMAGES]
            self.depth_topics = [t for t in cams if self._is_depth(t)]
            self.image_topics = [t for t in cams if t not in self.depth_topics]
            if not self.image_topics:
                raise DatasetError(f"{path}: no image topic (schemas {', '.join(FOXGLOVE_IMAGES + ROS_IMAGES)}); "
                                   f"its topics are {self.topics}")
            self.sidecar = Sidecar(Path(sidecar) if sidecar else sidecar_path(path))
            self.mapping = self.sidecar.mapping or self.guess_mapping()
            self._validate(self.mapping)
            self.calibration = Calibration.load(self.mapping.calibration) if self.mapping.calibration else None
            self._times = {t: self._r.log_times(t) for t in self.topics}
            base = self.mapping.base or self.mapping.wrist
            assert base is not None  # _validate has rejected a mapping without a camera
            self._timeline = self._times[base]
            joints = next((t for t, s in self.topics.items() if s == JOINT_STATE), None)
            state, names = self._joint_series(joints)
            t0 = int(self._timeline[0]) if len(self._timeline) else 0
            episode = metadata_values(self._r.metadata.get("episode", {}))  # an OBEYED recording's, if any
            meta = {"name": path.stem, "instruction": str(episode.get("instruction", "")),
                    "source": str(path), "format": "mcap", "topics": self.topics, "mapping": self.mapping.to_json()}
            super().__init__(path, meta, (self._timeline - t0) * 1e-9, state, None, names)
        except BaseException:
            self._r.close()
            raise

    # --- discovery ---------------------------------------------------------------------------------------
    def _is_depth(self, topic: str) -> bool:
        if "depth" in topic.lower():
            return True
        times = self._r.log_times(topic)
        if self.topics[topic] not in ("foxglove.RawImage", "sensor_msgs/msg/Image") or not len(times):
            return False
        return str(_get(self._decode(topic, int(times[0])), "encoding") or "") in DEPTH_ENCODINGS

    def guess_mapping(self) -> Mapping:
        base, wrist = guess_views(self.image_topics)
        depth = {}
        for view, cam in (("base", base), ("wrist", wrist)):
            match = _closest(cam, self.depth_topics) if cam else None
            if match:
                depth[view] = match
        return Mapping(base=base, wrist=wrist, state=None, action=None, depth=depth)

    def _validate(self, m: Mapping) -> None:
        validate_mapping(Mapping(base=m.base, wrist=m.wrist, state=None, action=None), self.image_topics, {})
        if m.base is None and m.wrist is None:
            raise DatasetError(f"no camera mapped; choose from {self.image_topics} with --base / --wrist")
        for view, topic in m.depth.items():
            if topic not in self.topics:
                raise DatasetError(f"depth topic {topic!r} ({view}) is not in the recording; its topics are "
                                   f"{sorted(self.topics)}")

    def save_mapping(self, m: Mapping) -> None:
        self._validate(m)
        self.sidecar.save_mapping(m)
        self.mapping = m

    def _joint_series(self, topic: str | None) -> tuple[np.ndarray | None, list[str]]:
        if topic is None or not len(self._timeline):
            return None, []
        rows, names = [], []
        for lt in self._timeline:
            msg = self._nearest(topic, int(lt))
            if msg is None:
                return None, []
            names = list(_get(msg, "name") or [])
            rows.append(list(_get(msg, "position") or []))
        width = max(len(r) for r in rows)
        return np.array([r + [np.nan] * (width - len(r)) for r in rows], np.float64), names

    # --- decoding ----------------------------------------------------------------------------------------
    def _decode(self, topic: str, log_time: int) -> Any:
        data = self._r.raw(topic, log_time)
        if data is None:
            raise DatasetError(f"{topic}: no message at log time {log_time}")
        schema = self.topics[topic]
        if schema.startswith("foxglove."):
            return json.loads(data)
        dec = self._decoders.get(topic)
        if dec is None:
            from mcap_ros2.decoder import DecoderFactory

            ch, sch = self._r.channel(topic), self._r.schema_of(topic)
            if ch is None or sch is None:
                raise DatasetError(f"{topic}: no channel or schema record in the recording")
            dec = DecoderFactory().decoder_for(ch.message_encoding, sch)
            if dec is None:
                raise DatasetError(f"{topic}: cannot decode {ch.message_encoding} messages of {schema} "
                                   "(JSON Foxglove or CDR ROS 2 channels can be read)")
            self._decoders[topic] = dec
        return dec(data)

    def _nearest(self, topic: str, log_time: int) -> Any:
        times = self._times.get(topic)
        if times is None or not len(times):
            return None
        j = int(np.clip(np.searchsorted(times, log_time), 1, len(times) - 1)) if len(times) > 1 else 0
        if j > 0 and abs(int(times[j - 1]) - log_time) <= abs(int(times[j]) - log_time):
            j -= 1
        return self._decode(topic, int(times[j]))

    def _image(self, topic: str, msg: Any) -> np.ndarray:
        schema = self.topics[topic]
        if schema == "foxglove.CompressedImage":
            return fg.decode_compressed_image(msg)
        if schema == "foxglove.RawImage":
            return _rgb_or_depth(fg.decode_raw_image(msg), str(msg["encoding"]))
        if schema == "sensor_msgs/msg/CompressedImage":
            return fg.decode_image_bytes(bytes(msg.data))
        return _rgb_or_depth(fg.decode_raw_image({"encoding": msg.encoding, "height": msg.height, "width": msg.width,
                                                  "step": msg.step, "data": fg.b64(bytes(msg.data))}), msg.encoding)

    def _calibration_topic(self, image_topic: str) -> str | None:
        return _closest(image_topic, [t for t, s in self.topics.items() if s in CALIBRATIONS])

    def _K(self, view: View, image_topic: str, lt: int) -> np.ndarray | None:
        if self.calibration is not None and view in self.calibration.K:
            return self.calibration.K[view]
        topic = self._calibration_topic(image_topic)
        if not topic:
            return None
        msg = self._nearest(topic, lt)
        if msg is None:
            return None
        k = _get(msg, "K") if self.topics[topic].startswith("foxglove.") else _get(msg, "k")
        return np.asarray(k, np.float64).reshape(3, 3)

    def view_size(self, view: View) -> tuple[int, int] | None:
        topic = getattr(self.mapping, view)
        if topic is None or not len(self._timeline):
            return None
        return tuple(self._image(topic, self._nearest(topic, int(self._timeline[0]))).shape[:2])

    def _frame(self, i: int, want: set[str]) -> EpisodeFrame:
        lt = int(self._timeline[i])
        views: dict[View, RecordedView] = {}
        for view in VIEWS:
            rv = RecordedView()
            topic = getattr(self.mapping, view)
            if topic is not None:
                if "rgb" in want:
                    rv.rgb = self._image(topic, self._nearest(topic, lt))
                if "depth" in want and view in self.mapping.depth:
                    d = self._image(self.mapping.depth[view], self._nearest(self.mapping.depth[view], lt))
                    rv.depth = d if d.dtype == np.float32 else fg.mm_to_depth(d)
                if "calibration" in want:
                    rv.K = self._K(view, topic, lt)
                    rv.T_world_cam = self.calibration.pose(view, 0, i) if self.calibration else None
            views[view] = rv
        return EpisodeFrame(index=i, stamp=float(self.stamps[i]), base=views["base"], wrist=views["wrist"])

    def close(self) -> None:
        self._r.close()


def _get(msg: Any, key: str) -> Any:
    return msg.get(key) if isinstance(msg, dict) else getattr(msg, key, None)


def _rgb_or_depth(img: np.ndarray, encoding: str) -> np.ndarray:
    """RGB uint8 for colour encodings; depth stays uint16 mm / float32 m."""
    if encoding == "bgr8":
        return np.ascontiguousarray(img[..., ::-1])
    if encoding == "rgba8":
        return np.ascontiguousarray(img[..., :3])
    if encoding in ("mono8", "8UC1"):
        return np.repeat(img[..., None], 3, axis=2)
    return img
