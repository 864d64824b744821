"""`obeyed studio`: the sim world, the grounding module, a viser UI and the FastAPI app in one process.

Threads: the live session's control loop (owns SAPIEN), the live view's display loop, the rollout
player, viser's own server, and uvicorn serving the FastAPI app on `api_port` (default port + 1).
Everything binds 127.0.0.1 unless `host` says otherwise: the studio drives a robot and has no auth.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import uvicorn
import viser

from app.evaluation import EvaluationTab, default_eval_dir, open_in_rollouts
from app.live import LiveView
from app.rollouts import RolloutBrowser, replay_router
from app.scene3d import Scene3D
from app.security import Access, access_for, announce, insecure_refusal, is_loopback
from app.server import create_app
from app.session import DEFAULT_MAX_STEPS, LiveSession, ScenarioChoice
from app.view_settings import SOFTWARE_SCENE_RATE, default_scene_rate
from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder
from obeyed_core.robot.urdf import write_robot_assets
from obeyed_core.sim.world import SimWorld, WorldConfig, default_assets_dir

DEFAULT_SCENARIO = ScenarioChoice(protocol="distractors", k=4, background=None, seed=0)


@dataclass
class Studio:
    """A running studio; `stop()` ends every thread and finishes any open recording."""

    server: viser.ViserServer
    session: LiveSession
    live: LiveView
    rollouts: RolloutBrowser
    api: uvicorn.Server
    url: str
    api_url: str
    episodes_dir: Path
    _api_thread: threading.Thread = field(repr=False)
    _stopped: bool = field(default=False, repr=False)

    def status_json(self) -> dict[str, Any]:
        """The live status as /api/status serves it."""
        snap = self.session.latest()
        st = (snap.status if snap is not None else self.session.status).to_json()
        st["rates_hz"] = {**st["rates_hz"], **self.live.rates_hz}  # sim from the worker, views from the display
        st["url"], st["api_url"] = self.url, self.api_url
        st["episodes_dir"] = str(self.episodes_dir)
        return st

    def wait(self) -> None:
        """Block until Ctrl-C, then stop."""
        try:
            while not self._stopped:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self.live.stop()
        self.rollouts.stop()
        self.session.stop()
        self.api.should_exit = True
        self._api_thread.join(5.0)
        with contextlib.suppress(Exception):
            self.server.stop()
        with contextlib.suppress(Exception):
            self.session.grounder.close()


def _start_api(studio_state: Any, host: str, port: int, access: Access | None = None,
               routers: tuple[Any, ...] = ()) -> tuple[uvicorn.Server, threading.Thread]:
    app = create_app(studio_state, access=access)
    for router in routers:
        app.include_router(router)
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False, lifespan="off")
    api = uvicorn.Server(config)
    thread = threading.Thread(target=api.run, name="obeyed-api", daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while not api.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"the FastAPI app did not start on {host}:{port} (port in use?)")
        time.sleep(0.05)
    return api, thread


class _LateState:
    """What create_app reads before the Studio object exists (set right after)."""

    def __init__(self, episodes_dir: Path) -> None:
        self.episodes_dir = episodes_dir
        self.studio: Studio | None = None

    def status_json(self) -> dict[str, Any]:
        return self.studio.status_json() if self.studio is not None else {"starting": True}


def run_studio(*, host: str = "127.0.0.1", port: int = 8080, api_port: int | None = None, vlm: str = "oracle",
               policy: str = "expert", episodes_dir: Path = Path("episodes"), size: tuple[int, int] = (360, 270),
               block: bool = True, scenario: ScenarioChoice | None = None,
               max_steps: int | None = None, dataset: Path | None = None, access: Access | None = None,
               insecure: bool = False, token_generated: bool = False, eval_dir: Path | None = None,
               scene_rate: str | None = None) -> Studio:
    """Start the studio and print its URLs; with `block` wait for Ctrl-C (then stop), else return it running.

    Args:
        host / port: the viser UI; the FastAPI app listens on host:`api_port` (default port + 1).
        vlm: grounding VLM spec ("oracle" = the sim oracle, "openai:URL#model", "hf:PATH").
        policy: "expert" (scripted expert) or "openpi:HOST:PORT".
        episodes_dir: where every episode's MCAP file goes (created when missing).
        size: camera resolution (width, height) of both sim cameras; also what is recorded.
        scenario: the scenario loaded at start (default distractors, k=4, seed 0).
        max_steps: cut episodes after this many 0.1 s steps (default: the session's 600).
        dataset: a LeRobot dataset folder or .mcap recording whose episodes the Rollouts tab lists too.
        access: the web API's token and Host rules (default: from `host`, see app.security).
        insecure: allow a `host` beyond loopback although the viser port cannot check the token.
        eval_dir: the folder whose `obeyed eval paper` reports the Evaluation tab lists (default
            `evaluations` beside `episodes_dir`).
        scene_rate: the "3D view rate" it starts with (default: `view_settings.default_scene_rate`, "off"
            when a loopback-only studio renders on the CPU, where its browser draws WebGL in software).
    """
    refusal = insecure_refusal(host, insecure)
    if refusal:
        raise ValueError(refusal)
    access = access or access_for(host)
    episodes_dir = Path(episodes_dir)
    episodes_dir.mkdir(parents=True, exist_ok=True)
    if dataset is not None:  # a dataset that does not open stops the start with one clear line
        from obeyed_core.datasets.catalog import open_dataset

        open_dataset(dataset)
    api_port = port + 1 if api_port is None else api_port
    session, grounder = _start_session(vlm, policy, episodes_dir, size, scenario, max_steps)
    server = _start_viewer(host, port)
    shown_host = host or "0.0.0.0"  # the real bind address; 0.0.0.0 = every interface of this machine
    if scene_rate is None:
        scene_rate = default_scene_rate(software_rendering=session.world.renders_in_software, loopback=is_loopback(host))
    live, rollouts = _build_tabs(server, session, episodes_dir, dataset, eval_dir, scene_rate,
                                 masks_url=f"http://{shown_host}:{api_port}/annotate")
    state = _LateState(episodes_dir)
    api, api_thread = _start_api(state, host, api_port, access, (replay_router(rollouts, f"http://{shown_host}:{port}"),))
    studio = Studio(server=server, session=session, live=live, rollouts=rollouts, api=api,
                    url=f"http://{shown_host}:{port}", api_url=f"http://{shown_host}:{api_port}",
                    episodes_dir=episodes_dir, _api_thread=api_thread)
    state.studio = studio
    _print_urls(studio, grounder)
    announce(access, host, api_port, "the studio API", generated=token_generated)
    if not is_loopback(host):
        print(f"WARNING: the viser UI on {host}:{port} has no access control (--insecure)", file=sys.stderr)
    if block:
        studio.wait()
    return studio


def _start_session(vlm: str, policy: str, episodes_dir: Path, size: tuple[int, int],
                   scenario: ScenarioChoice | None, max_steps: int | None) -> tuple[LiveSession, PerceptionGrounder]:
    """The sim world, its grounder and the live session, started on `scenario` (its control loop runs)."""
    world = SimWorld(WorldConfig(width=int(size[0]), height=int(size[1])))
    # Cross-view by geometry, not the paper's VLM matcher: it lifts the base selection with depth into the
    # wrist camera every cycle, so the held target stays selected through the grasp and the wrist view costs
    # no VLM call (measured figures in the README, "Backends").
    grounder = PerceptionGrounder(segmenter="sim", vlm=vlm, depth="sim",
                                  config=GrounderConfig(crossview="geometric"))
    session = LiveSession(world, grounder, episodes_dir=episodes_dir, policy=policy,
                          max_steps=DEFAULT_MAX_STEPS if max_steps is None else max_steps)
    session.start(scenario or DEFAULT_SCENARIO)
    return session, grounder


def _start_viewer(host: str, port: int) -> viser.ViserServer:
    """The viser server, themed, with the panel docked right and the 3D camera on the workspace."""
    server = viser.ViserServer(host=host, port=port, label="OBEYED Studio", verbose=False)
    server.gui.configure_theme(control_width="large", show_share_button=False, brand_color=(40, 90, 200))
    server.gui.main_panel.dock_right()
    server.gui.main_panel.set_width(430)
    # From the front right: the arm, the workspace and the bin in view, the base camera behind the robot.
    server.initial_camera.position = (1.55, -1.15, 1.0)
    server.initial_camera.look_at = (0.4, 0.08, 0.15)
    return server


def _build_tabs(server: viser.ViserServer, session: LiveSession, episodes_dir: Path, dataset: Path | None,
                eval_dir: Path | None, scene_rate: str, *, masks_url: str) -> tuple[LiveView, RolloutBrowser]:
    """The 3D robot and the Live, Rollouts, Evaluation and Masks tabs, in that order."""
    urdf = write_robot_assets(session.world.config.assets_dir or default_assets_dir())
    scene = Scene3D(server, urdf)
    tabs = server.gui.add_tab_group()
    live = LiveView(server, session, scene, tabs, scene_rate=scene_rate)
    rollouts = RolloutBrowser(server, episodes_dir, tabs, dataset=dataset, views=live.views, scene=scene)
    session.on_episode_end.append(lambda _p, _o: None if rollouts.refresh() else None)  # on the event thread
    EvaluationTab(server, default_eval_dir(episodes_dir) if eval_dir is None else Path(eval_dir), tabs,
                  open_episode=lambda path, frame: open_in_rollouts(rollouts, path, frame))
    with tabs.add_tab("Masks", viser.Icon.BRUSH):
        server.gui.add_markdown(
            f"Correct segmentation masks of recorded episodes and export training data on the "
            f"[mask-correction page]({masks_url}) (opens in a new tab).")
    return live, rollouts


def _print_urls(studio: Studio, grounder: PerceptionGrounder) -> None:
    """Where the operator finds each part of the running studio (the start-up lines of `obeyed studio`)."""
    print(f"OBEYED Studio: {studio.url}  (VLM: {grounder.vlm_label}; policy: {studio.session.status.policy})")
    print(f"  masks: {studio.api_url}/annotate")
    print(f"  API: {studio.api_url}/api/status  {studio.api_url}/api/episodes  {studio.api_url}/healthz")
    print(f"  episodes: {studio.episodes_dir.resolve()}")
    if studio.live.scene_rate.value == SOFTWARE_SCENE_RATE and studio.session.world.renders_in_software:
        print(f"  3D view: updated when the run stops, not while it runs: the cameras render in software "
              f"({studio.session.world.render_device}), so a browser on this machine draws WebGL on the same cores "
              f"(pick a \"3D view rate\" in the Live tab, or start with --scene-rate)")
