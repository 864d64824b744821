"""The 3D view's update rates, in a module without viser so the command line can offer them as choices.

Each 3D update makes the browser redraw for ~250 ms (viser's settle window); in headless software WebGL a
redraw takes ~120 ms of the page's only thread, so more than ~2 updates a second starve the camera streams
there. With a GPU, pick 10 Hz.
"""

from __future__ import annotations

#: The rates the operator picks from ("3D view rate"), label -> Hz (0 = no updates).
SCENE_RATES: dict[str, float] = {"10 Hz": 10.0, "5 Hz": 5.0, "2 Hz": 2.0, "1 Hz": 1.0, "off": 0.0}
DEFAULT_SCENE_RATE = "1 Hz"
