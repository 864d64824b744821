"""`obeyed bench studio`: the live stream's update rate per view in a real headless Chromium.

The studio runs the scripted expert; a MutationObserver on each live <img> counts `src` changes on the
browser's clock (a new src = a new sim frame: viser does not resend identical images). Several windows
are measured and their median reported, beside the studio-side rates from /api/status. Only windows in
which the expert ran throughout count: a window in which the episode ended is measured again.

`scene_rate` picks the "3D view rate" for the run (default: the one the studio starts with, see
`view_settings.default_scene_rate`): on a GPU-less page each 3D update makes the browser redraw the 3D canvas
in software, and camera frames arriving meanwhile are merged (the page shows only the newest), so the camera
rate depends on it; measuring with and without 3D updates shows what they cost.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

from app.browser import chromium_context, free_port, live_image, rate_hz, record_src_changes

#: Windows (per window asked for) that may be thrown away because the episode ended inside them.
MAX_DISCARDED = 3


def _api(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.loads(r.read())


def _restart(pg) -> None:  # noqa: ANN001
    """A fresh episode of the expert: reset the scene, run."""
    pg.get_by_role("button", name="reset", exact=True).click()
    time.sleep(1.0)
    pg.get_by_role("button", name="run", exact=True).click()
    time.sleep(1.5)


def _ran_throughout(before: dict, after: dict) -> bool:
    """Whether the expert ran through a whole window: running at both ends, in the same episode (its step
    count went on growing). A window in which the episode ended (settling, judging, paused) shows frames
    that stop changing, which says nothing about the stream's rate."""
    return (before.get("mode") == after.get("mode") == "running"
            and int(after.get("episode_step", 0)) > int(before.get("episode_step", 0)))


def bench_studio(*, size: tuple[int, int] = (360, 270), windows: int = 3, seconds: float = 5.0,
                 scene_rate: str | None = None, layout: str | None = None) -> dict:
    from app.studio import run_studio
    from app.view_settings import CAMERAS_LAYOUT, DEFAULT_LAYOUT, LAYOUTS, SCENE_RATES

    if scene_rate is not None and scene_rate not in SCENE_RATES:
        raise ValueError(f"unknown 3D view rate {scene_rate!r}; expected one of {tuple(SCENE_RATES)}")
    layout = DEFAULT_LAYOUT if layout is None else layout
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {LAYOUTS}")
    pair = layout == CAMERAS_LAYOUT

    with tempfile.TemporaryDirectory(prefix="obeyed-bench-") as tmp:
        studio = run_studio(host="127.0.0.1", port=free_port(), api_port=free_port(), size=size,
                            episodes_dir=Path(tmp) / "episodes", block=False, scene_rate=scene_rate)
        scene_rate = str(studio.live.scene_rate.value)
        try:
            with chromium_context() as ctx:
                pg = ctx.new_page()
                pg.goto(studio.url)
                for v in ("Base", "Wrist"):
                    live_image(pg, v).wait_for(timeout=90_000)
                with contextlib.suppress(Exception):
                    pg.locator("#webgl-software-rendering button").click(timeout=10_000)
                if layout != DEFAULT_LAYOUT:
                    pg.get_by_role("button", name=layout, exact=True).click()
                    live_image(pg, "Base", pair=pair).wait_for(timeout=30_000)
                pg.get_by_role("button", name="run", exact=True).click()
                time.sleep(1.5)
                rates: dict[str, list[float]] = {"base": [], "wrist": []}
                server: list[dict] = []
                discarded = 0
                while len(server) < windows and discarded < MAX_DISCARDED * windows:
                    before = _api(f"{studio.api_url}/api/status")
                    if before.get("mode") != "running":
                        _restart(pg)
                        continue
                    times = record_src_changes(pg, [live_image(pg, v, pair=pair) for v in ("Base", "Wrist")],
                                               seconds)
                    after = _api(f"{studio.api_url}/api/status")
                    if not _ran_throughout(before, after):
                        discarded += 1
                        continue
                    rates["base"].append(rate_hz(times[0]))
                    rates["wrist"].append(rate_hz(times[1]))
                    server.append(after.get("rates_hz", {}))
        finally:
            studio.stop()
    if not server:
        raise RuntimeError(f"no {seconds} s window with the expert running throughout in {discarded} tries")
    return {"base_hz": float(np.median(rates["base"])), "wrist_hz": float(np.median(rates["wrist"])),
            "windows": {k: [round(x, 2) for x in v] for k, v in rates.items()},
            "studio_side_hz": server[-1] if server else {}, "size": f"{size[0]}x{size[1]}", "seconds": seconds,
            "scene_rate": scene_rate, "layout": layout, "discarded_windows": discarded}


def print_studio_table(res: dict, console) -> None:  # noqa: ANN001
    from rich.table import Table

    t = Table(title=f"studio live stream in headless Chromium ({res['size']} cameras, expert running, "
                    f"3D view rate {res['scene_rate']}, layout {res['layout']})")
    for col in ("view", "median Hz", "windows (Hz)", "target", "ratio"):
        t.add_column(col, justify="right")
    for v in ("base", "wrist"):
        hz = res[f"{v}_hz"]
        t.add_row(v, f"{hz:.2f}", ", ".join(f"{x:.1f}" for x in res["windows"][v]), "10.0", f"{hz / 10.0:.2f}")
    console.print(t)
    console.print(f"studio-side rates: {res['studio_side_hz']}")
    if res.get("discarded_windows"):
        console.print(f"{res['discarded_windows']} window(s) measured again: the episode ended inside them")
