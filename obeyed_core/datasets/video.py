"""Frames of an mp4 by timestamp, with PyAV (FFmpeg bundled; AV1 and H.264 as lerobot writes them).

`VideoFile.frame_at(t)` returns the first frame whose presentation time is within half a frame of `t`.
Reading forward (playback, a grounding pass) continues the open decoder; a jump back or far ahead seeks
to the keyframe before `t` (lerobot encodes with a keyframe every 2 frames, so a seek decodes at most a
couple of frames).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np

#: A jump ahead of more than this many seconds seeks instead of decoding through.
SEEK_AHEAD_S = 1.0


def frame_seconds(frame: av.VideoFrame, name: str) -> float:
    """A decoded frame's presentation time in seconds (0 for a frame without a timestamp)."""
    if frame.pts is None:
        return float(frame.time or 0.0)
    if frame.time_base is None:
        raise ValueError(f"{name}: a frame has a timestamp but no time base to turn it into seconds; "
                         "re-encode the file (e.g. with ffmpeg) to give its stream one")
    return float(frame.pts * frame.time_base)


class VideoFile:
    def __init__(self, path: Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self.tolerance = 0.5 / self.fps
        self._lock = threading.Lock()
        self._container = av.open(str(self.path))
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        self._frames: Iterator[av.VideoFrame] | None = None
        self._last: tuple[float, np.ndarray] | None = None

    @property
    def frame_count(self) -> int:
        """Frames in the file: the container's count, else duration x fps."""
        n = int(self._stream.frames or 0)
        if n:
            return n
        dur = self._stream.duration
        if dur is not None and self._stream.time_base is not None:
            return round(float(dur * self._stream.time_base) * self.fps)
        return round(float(self._container.duration or 0) / 1e6 * self.fps)

    @property
    def size(self) -> tuple[int, int]:
        """(height, width)."""
        return int(self._stream.height), int(self._stream.width)

    def _seek(self, t: float) -> None:
        tb = self._stream.time_base
        if tb is None:
            raise ValueError(f"{self.path.name}: its video stream has no time base, so a time cannot be found "
                             "in it; re-encode the file (e.g. with ffmpeg) to give it one")
        self._container.seek(max(0, int((t - self.tolerance) / tb)), stream=self._stream, backward=True,
                             any_frame=False)
        self._frames = self._container.decode(self._stream)
        self._last = None

    def frame_at(self, t: float) -> np.ndarray:
        """The H x W x 3 uint8 frame shown at `t` seconds; ValueError when the file ends before."""
        with self._lock:
            if self._last is not None and abs(self._last[0] - t) <= self.tolerance:
                return self._last[1]
            if self._frames is None or self._last is None or t < self._last[0] or t > self._last[0] + SEEK_AHEAD_S:
                self._seek(t)
            assert self._frames is not None
            for frame in self._frames:
                ft = frame_seconds(frame, self.path.name)
                if ft < t - self.tolerance:
                    continue
                img = frame.to_ndarray(format="rgb24")
                self._last = (ft, img)
                if ft > t + self.tolerance:
                    raise ValueError(f"{self.path.name}: no frame at {t:.3f} s (next one is at {ft:.3f} s)")
                return img
            self._frames = None
            raise ValueError(f"{self.path.name}: the video ends before {t:.3f} s; the file is shorter than "
                             "the episode its metadata describes (re-encode or re-record it)")

    def close(self) -> None:
        with self._lock:
            self._container.close()
