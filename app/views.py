"""The studio's two big camera views, per browser: layout, enlarge, and live or replayed frames in them.

viser shows a GUI image at most at its own pixel width (CSS `max-width: 100%`, never upscaled), so a view is
only as large as the JPEG we send. Each browser (viser client) therefore gets its own two camera panels,
docked left, and the frames are resized for it to the width its layout gives a view: aspect-fit to the
browser's window height (read from the 3D canvas size the client reports) and to its width. The layout the
operator picks is kept in that browser's localStorage (viser's `client.local_storage`) and restored when it
reconnects. Clicking a view's "enlarge" control shows that view alone, as large as the window allows; "both"
brings the pair back.

The "cameras" layout is for browsers without a GPU. There viser's 3D canvas is drawn in software, about half a
second of CPU per full-size frame, and viser redraws it at least once a second even when nothing changes (its
render heartbeat), which no server setting turns off; the cost goes with the canvas's pixels. So that layout
shrinks the 3D view to a strip and shows both views in one image, side by side or stacked, whichever makes
them larger.

Frames come from one source at a time: the live display loop, or the rollout browser while it replays an
episode ("REPLAY: <episode>" stacked above each frame). Live frames pushed during a replay are dropped, so
leaving the replay restores the live stream with the next snapshot.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import viser

from app.layers import caption_strip
from app.view_settings import CAMERAS_LAYOUT, DEFAULT_LAYOUT, LAYOUTS
from obeyed_core.types import VIEWS, View

FOCUS = ("both", "base", "wrist")
STORAGE_KEY = "obeyed.studio.layout"
#: s: how long a page may take to answer for its saved layout. The request waits behind the whole scene the page
#: loads first: 3.6 s after a reload on this 2-core machine, longer under load (5 s lost a saved layout).
RESTORE_TIMEOUT_S = 60.0
CONTROL_PANEL_WIDTH = 430  # px: the control panel docked right (studio.py)
#: px the right dock takes from the 3D canvas: the control panel and its margin (measured in Chromium: a 1600 px
#: page with a 590 px left region reports a 572 px canvas, with a 264 px one an 898 px canvas).
RIGHT_DOCK_W = CONTROL_PANEL_WIDTH + 8
#: s after a panel width change during which canvas reports may still show the old width: re-read after it.
SETTLE_S = 0.8
PANEL_CHROME_H = 74  # px: a docked panel's drag bar, header and bottom margin (measured in Chromium)
IMAGE_PAD_H = 8  # px: below each image
PANEL_PAD_W = 24  # px: panel padding beside the image
MIN_3D_W = 240  # px: the 3D view keeps at least this much beside the cameras
SMALL_VIEW_W = 300  # px: each view in the "3D" layout
MIN_VIEW_W = 240
#: px: viser 1.1.1 never narrows its 3D canvas below this (its dock's MIN_CANVAS_PX): when the docks ask for
#: more, it narrows both docks instead, and the canvas size then no longer tells the window's width.
MIN_CANVAS_W = 120
STRIP_3D_W = 160  # px: the 3D canvas in the "cameras" layout, clear of that minimum so reports stay exact
PAIR_GAP = 8  # px: between the two views of the "cameras" layout's one image
JPEG_QUALITY = 80
PAD_GREY = 24
DEFAULT_WINDOW = (1600, 1000)  # until the browser reports its canvas size
SQUEEZED_WINDOW_W = 1280  # px: the window width assumed after viser squeezed the docks (see `_window_of`)
REPLAY_COLOR = (200, 90, 10)


def panel_title(shown: tuple[View, ...], pair: str = "") -> str:
    """The camera panel's tab title: browser tests and `obeyed bench studio` find each view's <img> by it
    (viser gives a GUI image no alt text or id), so it must be text nothing else on the page shows: the 3D
    view's frustum labels already read "base camera" and "wrist camera"."""
    if pair:
        return " | ".join(shown) + " cameras"
    return " + ".join(shown) + " cameras" if len(shown) > 1 else f"{shown[0]} camera (enlarged)"


@dataclass(frozen=True)
class Placement:
    """Where a browser's camera views go: the views shown (stacked in one panel docked left), the left
    region's width and each view's width."""

    shown: tuple[View, ...]
    region_w: int
    view_w: int
    #: "" for one image per view; "row" or "column" for both views in one image (the "cameras" layout).
    pair: str = ""


def placement(layout: str, focus: str, window: tuple[int, int], aspect: float) -> Placement:
    """The geometry of `layout` with `focus` ("both" or one view) in a window of `window` = (w, h) px.

    `aspect` is a frame's height / width (caption strip included). Stacked views share the window height;
    a view is never wider than its share of the height allows (aspect-fit), nor than the width left of the
    control panel and a minimal 3D view."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {LAYOUTS}")
    if focus not in FOCUS:
        raise ValueError(f"unknown focus {focus!r}; expected one of {FOCUS}")
    win_w, win_h = window
    if layout == CAMERAS_LAYOUT:
        return _cameras_placement(focus, win_w, win_h, aspect)
    free_w = max(2 * MIN_VIEW_W, win_w - CONTROL_PANEL_WIDTH - PANEL_PAD_W)  # left of the controls
    keep_3d = MIN_3D_W
    if focus != "both":  # one view alone, as large as the window allows
        w = min(free_w - keep_3d, int((win_h - PANEL_CHROME_H - IMAGE_PAD_H) / aspect))
        return Placement((focus,), max(MIN_VIEW_W, w) + PANEL_PAD_W, max(MIN_VIEW_W, w))  # type: ignore[arg-type]
    if layout == "3D":
        return Placement(VIEWS, SMALL_VIEW_W + PANEL_PAD_W, SMALL_VIEW_W)
    w = min(free_w - keep_3d, int((win_h - PANEL_CHROME_H - 2 * IMAGE_PAD_H) / (2 * aspect)))
    return Placement(VIEWS, max(MIN_VIEW_W, w) + PANEL_PAD_W, max(MIN_VIEW_W, w))


def _cameras_placement(focus: str, win_w: int, win_h: int, aspect: float) -> Placement:
    """The "cameras" layout: the left region takes all the width viser gives up (the 3D canvas keeps its
    minimal strip) and shows both views in one image, in a row or a column, whichever is larger (or the
    enlarged view alone)."""
    region_w = max(2 * MIN_VIEW_W + PAIR_GAP + PANEL_PAD_W, win_w - RIGHT_DOCK_W - STRIP_3D_W)
    free_w, free_h = region_w - PANEL_PAD_W, win_h - PANEL_CHROME_H - IMAGE_PAD_H
    if focus != "both":
        return Placement((focus,), region_w, max(MIN_VIEW_W, min(free_w, int(free_h / aspect))))  # type: ignore[arg-type]
    row = min((free_w - PAIR_GAP) // 2, int(free_h / aspect))
    column = min(free_w, int((free_h - PAIR_GAP) / (2 * aspect)))
    pair, w = ("row", row) if row >= column else ("column", column)
    return Placement(VIEWS, region_w, max(MIN_VIEW_W, w), pair)


def pair_image(a: np.ndarray, b: np.ndarray, pair: str) -> np.ndarray:
    """Two equal-size view frames in one image, `pair` "row" (side by side) or "column", a dark gap between."""
    if pair == "row":
        gap = np.full((a.shape[0], PAIR_GAP, 3), PAD_GREY, np.uint8)
        return np.hstack([a, gap, b])
    if pair == "column":
        gap = np.full((PAIR_GAP, a.shape[1], 3), PAD_GREY, np.uint8)
        return np.vstack([a, gap, b])
    raise ValueError(f"unknown pair arrangement {pair!r}; expected 'row' or 'column'")


def fit_box(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """`img` scaled to fit `width` x `height` (aspect kept) and centred on a dark pad of exactly that size.

    Every frame of a view then has the same size whatever its layer's caption strips, so the page layout
    never jumps and a view never overflows its share of the window."""
    h, w = img.shape[:2]
    if (w, h) == (width, height):
        return img
    s = min(width / w, height / h)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    small = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR if s > 1 else cv2.INTER_AREA)
    if (nw, nh) == (width, height):
        return small
    out = np.full((height, width, 3), PAD_GREY, np.uint8)
    y, x = (height - nh) // 2, (width - nw) // 2
    out[y:y + nh, x:x + nw] = small
    return out


def replay_banner(img: np.ndarray, text: str) -> np.ndarray:
    """`img` with an orange "REPLAY: ..." strip stacked on top, so a replayed frame is never taken for live."""
    return np.vstack([caption_strip(img.shape[1], img.shape[0], text, REPLAY_COLOR), img])


@dataclass
class ClientViews:
    """One browser's camera panels and view controls."""

    client: viser.ClientHandle
    layout: str = DEFAULT_LAYOUT
    focus: str = "both"
    window: tuple[int, int] = DEFAULT_WINDOW
    placed: Placement | None = None
    canvas: tuple[int, int] = (1, 1)  # the canvas size the browser last reported at full resolution
    panels: list[viser.PanelHandle] = field(default_factory=list)
    images: dict[View, viser.GuiImageHandle] = field(default_factory=dict)
    pair: viser.GuiImageHandle | None = None  # both views in one image (the "cameras" layout)
    controls: tuple[viser.GuiButtonGroupHandle, viser.GuiButtonGroupHandle] | None = None
    changed_at: float = 0.0  # time.monotonic() of the last panel width change
    recheck: threading.Timer | None = None  # re-reads the canvas once the last width change has settled


class CameraViews:
    """Every connected browser's camera views (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, blank: np.ndarray) -> None:
        self.server = server
        self._lock = threading.RLock()
        self._clients: dict[int, ClientViews] = {}
        self._last: dict[View, np.ndarray] = {v: blank for v in VIEWS}
        h, w = blank.shape[:2]
        #: Height / width of every view's frame: the camera image and one caption strip.
        self.aspect = (h + caption_strip(w, h, "x", (0, 0, 0)).shape[0]) / w
        #: The server-scoped folder (in the control panel) each browser's layout buttons go into.
        self.controls_folder: viser.GuiFolderHandle | None = None
        self.replaying: str | None = None  # the episode shown instead of the live stream
        self.frames_sent: dict[View, int] = {v: 0 for v in VIEWS}
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    # ------------------------------------------------------------------------------------------ clients
    def _connect(self, client: viser.ClientHandle) -> None:
        cv = ClientViews(client)
        with self._lock:
            self._clients[client.client_id] = cv
        client.camera.on_update(lambda _c: self._resized(cv))
        self._apply(cv)
        # The saved layout is read off viser's event loop: the answer arrives on that loop.
        threading.Thread(target=self._restore, args=(cv,), name="obeyed-views-restore", daemon=True).start()

    def _restore(self, cv: ClientViews) -> None:
        try:
            saved = cv.client.local_storage.get_item(STORAGE_KEY, timeout=RESTORE_TIMEOUT_S)
        except RuntimeError:
            return  # a browser that blocks localStorage (or left) keeps the default layout
        except TimeoutError:
            print(f"studio: browser {cv.client.client_id} did not say its saved layout within "
                  f"{RESTORE_TIMEOUT_S:.0f} s; it keeps {cv.layout!r}", file=sys.stderr)
            return
        if saved in LAYOUTS and saved != cv.layout:
            cv.layout = saved
            self._apply(cv)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            cv = self._clients.pop(client.client_id, None)
        if cv is not None and cv.recheck is not None:
            cv.recheck.cancel()

    def _window_of(self, cv: ClientViews) -> tuple[int, int]:
        """The browser's window size from the 3D canvas size its camera reports: the canvas fills the height
        and the width between the docked panels, so the window is that width plus both docks. (Before the
        page has docked its panels the canvas spans the whole window; the estimate is then too wide, which
        the height-fit of the views absorbs, and the next report, after the docks, corrects it.)"""
        cam = cv.client.camera
        try:
            cw, ch = int(cam.image_width), int(cam.image_height)
        except Exception:
            return cv.window
        if cw <= 0 or ch <= 0:
            return cv.window
        seen_w, seen_h = cv.canvas
        if cw < seen_w and abs(cw / ch - seen_w / seen_h) < 0.02:
            # The same shape, smaller: viser lowered the canvas resolution (its adaptive pixel ratio, down to
            # 0.75x when the page draws slowly), not the window. Sizing to that would shrink the views.
            return cv.window
        cv.canvas = (cw, ch)
        left = cv.placed.region_w if cv.placed is not None else 0
        if left and cw < (MIN_CANVAS_W + STRIP_3D_W) // 2:
            # viser squeezed the docks to keep its minimal canvas: the window is narrower than the docks asked
            # for, by an unknown amount. Fall back to the smallest window the views are laid out for; the
            # canvas then widens, and its next report tells the width.
            return SQUEEZED_WINDOW_W, ch
        return cw + left + RIGHT_DOCK_W, ch

    def _resized(self, cv: ClientViews) -> None:
        """A canvas report: refit the views to the window it implies, once the last width change has settled
        (a report sent before the page applied it would imply the wrong window)."""
        with self._lock:
            wait = cv.changed_at + SETTLE_S - time.monotonic()
            if wait > 0:
                if cv.recheck is None:
                    cv.recheck = threading.Timer(wait, self._recheck, (cv,))
                    cv.recheck.daemon = True
                    cv.recheck.start()
                return
            win = self._window_of(cv)
            if abs(win[0] - cv.window[0]) > 24 or abs(win[1] - cv.window[1]) > 24:
                cv.window = win
                self._apply(cv)

    def _recheck(self, cv: ClientViews) -> None:
        with self._lock:
            cv.recheck = None
        if cv.client.client_id in self._clients:
            self._resized(cv)

    def set_layout(self, cv: ClientViews, layout: str, focus: str | None = None) -> None:
        """Switch one browser's layout (kept in its localStorage) and/or focus, and redraw its panels."""
        if layout not in LAYOUTS:
            raise ValueError(f"unknown layout {layout!r}; expected one of {LAYOUTS}")
        if layout != cv.layout:
            cv.client.local_storage.set_item(STORAGE_KEY, layout)
        cv.layout, cv.focus = layout, focus or cv.focus
        self._apply(cv)

    def shows_3d(self) -> bool:
        """Whether some open page shows the 3D view: any page not in the "cameras" layout (where it is a
        strip). No page open counts as shown: a page that connects gets the scene as it is."""
        with self._lock:
            clients = list(self._clients.values())
        return not clients or any(cv.layout != CAMERAS_LAYOUT for cv in clients)

    def client_views(self, client_id: int) -> ClientViews | None:
        return self._clients.get(client_id)

    def _box(self, view_w: int) -> tuple[int, int]:
        """A view's frame size at `view_w`: a camera image with one caption strip above it."""
        return view_w, round(view_w * self.aspect)

    def _apply(self, cv: ClientViews) -> None:
        """Fit a browser's panel to its layout: a new width for the same views resizes the panel and its
        frames in place (the page keeps its <img> elements); other views shown rebuild the panel."""
        with self._lock:
            p = placement(cv.layout, cv.focus, cv.window, self.aspect)
            if p == cv.placed and cv.panels:
                return
            cv.changed_at = time.monotonic()
            if cv.placed is not None and (cv.placed.shown, cv.placed.pair) == (p.shown, p.pair) and cv.panels:
                if p.region_w != cv.placed.region_w:
                    cv.panels[0].set_width(p.region_w)
                cv.placed = p
                for view, handle in cv.images.items():
                    self._send(handle, self._last[view], p.view_w, {})
                self._send_pair(cv, {})
                return
            self._rebuild(cv, p)

    def _rebuild(self, cv: ClientViews, p: Placement) -> None:
        """Create a browser's camera panel for placement `p`, replacing the old one."""
        with self._lock:
            for panel in cv.panels:
                with contextlib.suppress(Exception):
                    panel.remove()
            cv.panels, cv.images, cv.pair, cv.placed = [], {}, None, p
            gui = cv.client.gui
            panel = gui.add_panel()
            with panel.add_tab(panel_title(p.shown, p.pair), viser.Icon.CAMERA):
                if p.pair:
                    cv.pair = gui.add_image(self._pair_of(p, {}), label=None, format="jpeg",
                                            jpeg_quality=JPEG_QUALITY)
                for view in p.shown if not p.pair else ():
                    cv.images[view] = gui.add_image(fit_box(self._last[view], *self._box(p.view_w)), label=None,
                                                    format="jpeg", jpeg_quality=JPEG_QUALITY)
            panel.dock_left()
            panel.set_width(p.region_w)
            cv.panels.append(panel)
            self._build_controls(cv)

    def _build_controls(self, cv: ClientViews) -> None:
        """The per-browser layout and enlarge buttons, at the top of the control panel's Views folder."""
        if cv.controls is not None or self.controls_folder is None:
            return
        with self.controls_folder:
            layout = cv.client.gui.add_button_group("Layout", LAYOUTS)
            focus = cv.client.gui.add_button_group("Enlarge", FOCUS)
        cv.controls = (layout, focus)

        @layout.on_click
        def _(e: viser.GuiEvent) -> None:
            self.set_layout(cv, e.target.value, focus="both")

        @focus.on_click
        def _(e: viser.GuiEvent) -> None:
            self.set_layout(cv, cv.layout, focus=e.target.value)

    # ------------------------------------------------------------------------------------------ frames
    def _send(self, handle: viser.GuiImageHandle, img: np.ndarray, view_w: int,
              resized: dict[int, np.ndarray]) -> None:
        """Show `img` in one browser's view image at that view's width `view_w` (fitted to its box).

        `resized` maps a width to `img` fitted to it: the browsers one frame goes to share it, so the frame
        is resized once per width, not once per browser."""
        if view_w not in resized:
            resized[view_w] = fit_box(img, *self._box(view_w))
        with contextlib.suppress(Exception):  # a browser closing mid-update
            handle.image = resized[view_w]

    def _pair_of(self, p: Placement, made: dict[tuple[int, str], np.ndarray]) -> np.ndarray:
        """Both views' latest frames in one image for placement `p` (`made`: the images already built for this
        frame, by width and arrangement, shared by the browsers)."""
        key = (p.view_w, p.pair)
        if key not in made:
            box = self._box(p.view_w)
            base, wrist = (fit_box(self._last[v], *box) for v in VIEWS)
            made[key] = pair_image(base, wrist, p.pair)
        return made[key]

    def _send_pair(self, cv: ClientViews, made: dict[tuple[int, str], np.ndarray]) -> None:
        if cv.pair is None or cv.placed is None or not cv.placed.pair:
            return
        img = self._pair_of(cv.placed, made)
        with contextlib.suppress(Exception):  # a browser closing mid-update
            cv.pair.image = img

    def push(self, frames: dict[View, np.ndarray], *, replay: str | None = None) -> bool:
        """Show `frames` (view -> image at camera resolution) in every browser; False when dropped (a live
        frame while an episode replays)."""
        if replay is None and self.replaying is not None:
            return False
        with self._lock:
            clients = list(self._clients.values())
            for view, img in frames.items():
                if replay is not None:
                    img = replay_banner(img, f"REPLAY: {replay}")
                self._last[view] = img
                resized: dict[int, np.ndarray] = {}
                for cv in clients:
                    h = cv.images.get(view)
                    if h is not None and cv.placed is not None:
                        self._send(h, img, cv.placed.view_w, resized)
                self.frames_sent[view] += 1
            made: dict[tuple[int, str], np.ndarray] = {}
            for cv in clients:
                self._send_pair(cv, made)
        return True

    def enter_replay(self, name: str) -> None:
        self.replaying = name

    def leave_replay(self) -> None:
        self.replaying = None
