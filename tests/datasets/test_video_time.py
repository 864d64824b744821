"""A decoded frame's time: pts x time base, and a clear error when the stream gives no time base."""

from __future__ import annotations

from fractions import Fraction
from types import SimpleNamespace

import pytest

from obeyed_core.datasets.video import frame_seconds


def test_frame_time_is_pts_times_time_base() -> None:
    frame = SimpleNamespace(pts=1536, time_base=Fraction(1, 15360), time=0.1)
    assert frame_seconds(frame, "cam.mp4") == pytest.approx(0.1)


def test_frame_without_a_timestamp_is_at_zero() -> None:
    assert frame_seconds(SimpleNamespace(pts=None, time_base=None, time=None), "cam.mp4") == 0.0


def test_timestamp_without_time_base_names_the_file_and_the_fix() -> None:
    with pytest.raises(ValueError, match=r"cam\.mp4: a frame has a timestamp but no time base.*re-encode"):
        frame_seconds(SimpleNamespace(pts=1536, time_base=None, time=None), "cam.mp4")
