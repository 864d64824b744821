"""LeRobot's video files: the encoder lerobot 0.3.x picks (AV1, else H.264), one mp4 per image key per
episode with frame i at pts i / fps, and the `info` block its get_video_info writes for a video feature.
Both the episode export and the dataset writer encode through here."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

#: Encoders tried by video_codec="auto": lerobot's default first, then H.264 (readers accept both).
AUTO_CODECS: tuple[str, ...] = ("libsvtav1", "libx264", "libopenh264")
CODEC_ALIASES: dict[str, str] = {"av1": "libsvtav1", "h264": "libx264", "hevc": "libx265"}
#: lerobot's encode_video_frames defaults (g=2 keeps random access cheap for training-time decoding).
ENCODER_OPTIONS: dict[str, dict[str, str]] = {
    "libsvtav1": {"g": "2", "crf": "30"},
    "libx264": {"g": "2", "crf": "30"},
    "libx265": {"g": "2", "crf": "30"},
    "libopenh264": {"g": "2"},
}


def pick_encoder(video_codec: str = "auto") -> str:
    """The PyAV encoder name for `video_codec` ("auto", "av1"/"libsvtav1", "h264"/"libx264", ...)."""
    wanted = AUTO_CODECS if video_codec == "auto" else (CODEC_ALIASES.get(video_codec, video_codec),)
    for name in wanted:
        try:
            av.codec.Codec(name, "w")
        except (av.codec.codec.UnknownCodecError, ValueError):
            continue
        return name
    raise RuntimeError(f"no usable video encoder for {video_codec!r} in this PyAV build (tried {', '.join(wanted)})")


class VideoWriter:
    """One mp4 per image key per episode, frame i at pts i / fps (what lerobot's timestamp decoding expects)."""

    def __init__(self, path: Path, encoder: str, fps: int, height: int, width: int) -> None:
        if height % 2 or width % 2:
            raise ValueError(f"{path.name}: yuv420p video needs even image sizes, got {width}x{height}")
        path.parent.mkdir(parents=True, exist_ok=True)
        self._out = av.open(str(path), "w")
        stream = self._out.add_stream(encoder, rate=fps, options=dict(ENCODER_OPTIONS.get(encoder, {})))
        if not isinstance(stream, av.VideoStream):
            self._out.close()
            raise ValueError(f"{encoder} is not a video encoder")
        self._stream = stream
        self._stream.pix_fmt = "yuv420p"
        self._stream.width, self._stream.height = width, height
        self._stream.codec_context.time_base = Fraction(1, fps)
        self._next = 0

    def add(self, rgb: np.ndarray) -> None:
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts, frame.time_base = self._next, self._stream.codec_context.time_base
        self._next += 1
        for packet in self._stream.encode(frame):
            self._out.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._out.mux(packet)
        self._out.close()


def video_info(path: Path) -> dict[str, Any]:
    """The `info` block lerobot's get_video_info writes for a video feature, read back from the file."""
    with av.open(str(path)) as f:
        s = f.streams.video[0]
        if s.base_rate is None:
            raise ValueError(f"{path}: the video stream has no frame rate")
        pix_fmt = s.codec_context.pix_fmt or s.format.name
        channels = 1 if "gray" in pix_fmt else 4 if ("rgba" in pix_fmt or "yuva" in pix_fmt) else 3
        return {
            "video.height": s.height, "video.width": s.width, "video.codec": s.codec.canonical_name,
            "video.pix_fmt": pix_fmt, "video.is_depth_map": False, "video.fps": int(s.base_rate),
            "video.channels": channels, "has_audio": len(f.streams.audio) > 0,
        }  # fmt: skip
