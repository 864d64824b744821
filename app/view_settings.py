"""The studio's view settings that the command line offers too (`obeyed bench studio --scene-rate/--layout`),
in a module without viser so argparse can list them as choices.

Both settings trade the 3D view for the camera streams in a browser without a GPU. There viser's 3D canvas is
drawn in software: a full-size frame (842 x 1080 px at 1920 x 1080) costs about half a second of CPU, most of it
filling pixels (the robot and scene meshes have ~5,000 triangles). Each 3D update makes the page redraw for
~250 ms (viser's settle window), and camera images that arrive meanwhile wait for that frame, so more than
~1 update a second starves the camera streams there. Beside that, viser redraws the canvas once a second
whatever changes (its render heartbeat), which only a smaller canvas makes cheaper: the "cameras" layout.
With a GPU, pick 10 Hz and any layout.
"""

from __future__ import annotations

#: The rates the operator picks from ("3D view rate"), label -> Hz (0 = no updates).
SCENE_RATES: dict[str, float] = {"10 Hz": 10.0, "5 Hz": 5.0, "2 Hz": 2.0, "1 Hz": 1.0, "off": 0.0}
DEFAULT_SCENE_RATE = "1 Hz"

#: The camera layouts the operator picks from (see `app.views`): both views stacked beside a smaller 3D view;
#: the 3D view large beside small camera views; or the cameras alone, in one image, the 3D view a strip.
#: In the "cameras" layout the studio also stops updating the 3D view while every open page shows it.
LAYOUTS = ("cameras + 3D", "3D", "cameras")
DEFAULT_LAYOUT = "cameras + 3D"
CAMERAS_LAYOUT = "cameras"
