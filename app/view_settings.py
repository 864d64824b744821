"""The studio's view settings that the command line offers too (`obeyed bench studio --scene-rate/--layout`),
in a module without viser so argparse can list them as choices.

Both settings trade the 3D view for the camera streams in a browser without a GPU. There viser's 3D canvas is
drawn in software: a full-size frame (842 x 1080 px at 1920 x 1080) costs 0.2-0.5 s of CPU, most of it filling
pixels (the robot and scene meshes have ~5,000 triangles). Each 3D update makes the page redraw for ~250 ms
(viser's settle window): about two software frames, and camera images that arrive meanwhile wait for them.
Beside that, viser redraws the canvas once a second whatever changes (its render heartbeat), which only a
smaller canvas makes cheaper: the "cameras" layout. With a GPU, pick 10 Hz and any layout.

So the studio starts with no 3D updates while a policy runs when the browser has to share a GPU-less machine
with it (`default_scene_rate`): on 2 cores, with the expert running, 1 Hz of updates took the live camera
streams from 10.0 to 7.8 Hz. The 3D view still shows every new scene and the pose whenever the run stops.
"""

from __future__ import annotations

#: The rates the operator picks from ("3D view rate"), label -> Hz (0 = no updates).
SCENE_RATES: dict[str, float] = {"10 Hz": 10.0, "5 Hz": 5.0, "2 Hz": 2.0, "1 Hz": 1.0, "off": 0.0}
DEFAULT_SCENE_RATE = "1 Hz"
#: The rate for a browser that draws the 3D view in software on the studio's own cores.
SOFTWARE_SCENE_RATE = "off"

#: The camera layouts the operator picks from (see `app.views`): both views stacked beside a smaller 3D view;
#: the 3D view large beside small camera views; or the cameras alone, in one image, the 3D view a strip.
#: In the "cameras" layout the studio also stops updating the 3D view while every open page shows it.
LAYOUTS = ("cameras + 3D", "3D", "cameras")
DEFAULT_LAYOUT = "cameras + 3D"
CAMERAS_LAYOUT = "cameras"


def default_scene_rate(*, software_rendering: bool, loopback: bool) -> str:
    """The 3D view rate the studio starts with.

    A studio that serves only this machine (`loopback`) has its browser here too, and one that renders its
    cameras in software (`software_rendering`: SAPIEN found no GPU) leaves that browser no GPU either: its
    WebGL is drawn on the cores the control loop needs, so 3D updates wait until the run stops. Anywhere
    else the browser's frames cost this machine nothing, and the 3D view follows the arm at 1 Hz.
    """
    return SOFTWARE_SCENE_RATE if software_rendering and loopback else DEFAULT_SCENE_RATE
