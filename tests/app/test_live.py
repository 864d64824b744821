"""When the live view updates the 3D view: at the chosen rate while a policy runs, and always when the run
stops, so a browser that gets no live 3D updates (a GPU-less one) still sees where the arm ended up."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from app.live import LiveView
from app.view_settings import DEFAULT_SCENE_RATE, SOFTWARE_SCENE_RATE, default_scene_rate


def _live(rate: str) -> tuple[LiveView, list[str]]:
    """A LiveView without a viser server: only the 3D-update decision runs; each update records its mode."""
    live = LiveView.__new__(LiveView)
    live.scene_rate = SimpleNamespace(value=rate)  # type: ignore[assignment]
    live.teleop = SimpleNamespace(dragging=False)  # type: ignore[assignment]
    live.views = SimpleNamespace(shows_3d=lambda: True)  # type: ignore[assignment]
    live._mode, live._force_3d, live._last_3d, live._count_3d = "", True, 0.0, 0
    shown: list[str] = []
    live._show_3d = lambda snap, clouds: shown.append(snap.status.mode)  # type: ignore[method-assign]
    return live, shown


def _snap(mode: str) -> SimpleNamespace:
    return SimpleNamespace(status=SimpleNamespace(mode=mode), teleop_active=False, teleop_at_goal=True)


@pytest.mark.parametrize("rate", ["off", "1 Hz"])
def test_the_pose_is_shown_whenever_the_run_stops(rate: str) -> None:
    live, shown = _live(rate)
    modes = ["paused"] + ["running"] * 30 + ["paused"] * 5 + ["running"] * 5
    for i, mode in enumerate(modes):  # snapshots 0.1 s apart
        live._update_3d(_snap(mode), 100.0 + 0.1 * i, replaying=False)  # type: ignore[arg-type]
    if rate == "off":  # only where the mode changed: start, run, stop, run again
        assert shown == ["paused", "running", "paused", "running"]
    else:  # 1 Hz while it runs, and the stop at once (it came 0.1 s after a 1 Hz update)
        assert shown.count("paused") == 2 and 4 <= shown.count("running") <= 6
        assert shown[shown.index("paused", 1) - 1] == "running"


def test_a_studio_sharing_a_gpu_less_machine_with_its_browser_starts_without_live_3d_updates() -> None:
    assert default_scene_rate(software_rendering=True, loopback=True) == SOFTWARE_SCENE_RATE == "off"
    # A browser elsewhere, or a machine with a GPU: the 3D view follows the arm.
    assert default_scene_rate(software_rendering=True, loopback=False) == DEFAULT_SCENE_RATE
    assert default_scene_rate(software_rendering=False, loopback=True) == DEFAULT_SCENE_RATE


def test_an_unknown_3d_view_rate_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="expected one of"):
        LiveView(None, None, None, None, scene_rate="3 Hz")  # type: ignore[arg-type]
