"""When the live view updates the 3D view: at the chosen rate while a policy runs, and always when the run
stops, so a browser that gets no live 3D updates (a GPU-less one) still sees where the arm ended up."""

from __future__ import annotations

from pathlib import Path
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


def _studio(rate: str, device: str) -> SimpleNamespace:
    from obeyed_core.sim.scene import is_software_renderer

    world = SimpleNamespace(render_device=device, renders_in_software=is_software_renderer(device))
    return SimpleNamespace(url="http://127.0.0.1:8080", api_url="http://127.0.0.1:8081", episodes_dir=Path("episodes"),
                           live=SimpleNamespace(scene_rate=SimpleNamespace(value=rate)),
                           session=SimpleNamespace(world=world, status=SimpleNamespace(policy="scripted expert")))


def test_the_start_up_lines_give_software_rendering_as_the_reason_only_when_it_is(capsys: pytest.CaptureFixture) -> None:
    from app.studio import _print_urls

    grounder = SimpleNamespace(vlm_label="sim oracle")
    _print_urls(_studio("off", "llvmpipe (LLVM 15.0.6, 256 bits)"), grounder)  # type: ignore[arg-type]
    assert "render in software (llvmpipe" in capsys.readouterr().out
    _print_urls(_studio("off", "NVIDIA GeForce RTX 4090"), grounder)  # type: ignore[arg-type]  # --scene-rate off
    assert "software" not in capsys.readouterr().out
    _print_urls(_studio("1 Hz", "llvmpipe (LLVM 15.0.6, 256 bits)"), grounder)  # type: ignore[arg-type]
    assert "3D view" not in capsys.readouterr().out
