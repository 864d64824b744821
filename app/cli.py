"""The studio's commands, added to `obeyed` through the `obeyed.commands` entry point (see pyproject.toml):
`obeyed studio`, `obeyed serve grounding`, `obeyed bench studio`. The library never imports this module.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.view_settings import DEFAULT_LAYOUT, DEFAULT_SCENE_RATE, LAYOUTS, SCENE_RATES, SOFTWARE_SCENE_RATE
from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def cmd_studio(args: argparse.Namespace) -> int:
    from app.security import insecure_refusal

    api_port = args.port + 1 if args.api_port is None else args.api_port
    refusal = insecure_refusal(args.host, args.insecure)
    if refusal:
        raise common.CliError(refusal)
    common.check_port(args.host, args.port, "studio (viser)")
    common.check_port(args.host, api_port, "studio API")
    size = common.parse_size(args.size)
    access = _access(args)
    from app.studio import run_studio  # SAPIEN and viser: only once the command line is known to be good

    run_studio(host=args.host, port=args.port, api_port=api_port, vlm=args.vlm, policy=args.policy,
               episodes_dir=Path(args.episodes), size=size, block=True,
               dataset=Path(args.dataset) if args.dataset else None,
               eval_dir=Path(args.eval_dir) if args.eval_dir else None,
               access=access, insecure=args.insecure, token_generated=_generated(args), scene_rate=args.scene_rate)
    return 0


def _access(args: argparse.Namespace):  # noqa: ANN202
    from app.security import access_for

    try:
        return access_for(args.host, token=args.token, allow_hosts=args.allow_host or ())
    except ValueError as e:
        raise common.CliError(str(e)) from None


def _generated(args: argparse.Namespace) -> bool:
    import os

    from app.security import TOKEN_ENV

    return not (args.token or os.environ.get(TOKEN_ENV))


def cmd_bench_studio(args: argparse.Namespace) -> int:
    from app.bench import bench_studio, print_studio_table

    res = bench_studio(size=common.parse_size(args.size), windows=args.windows, seconds=args.seconds,
                       scene_rate=args.scene_rate, layout=args.layout)
    print_studio_table(res, common.stderr_console())
    common.json_line({k: res[k] for k in ("base_hz", "wrist_hz", "studio_side_hz", "size", "scene_rate", "layout")})
    return 0


def cmd_serve_grounding(args: argparse.Namespace) -> int:
    import uvicorn

    from app.grounding_service import create_service
    from app.security import announce

    common.check_port(args.host, args.port, "grounding service")
    access = _access(args)
    # Builds the backends now: a bad --segmenter / --vlm / --depth ends here in one line, before listening.
    spec = common.grounder_spec(args)
    app = create_service(segmenter=spec.segmenter, vlm=spec.vlm, depth=spec.depth, config=spec.config, access=access)
    announce(access, args.host, args.port, "the grounding service", generated=_generated(args))
    print(f"grounding service listening on http://{args.host}:{args.port} (docs at /docs, VLM {args.vlm})",
          file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level="info")
    return 0


def _add_access_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--token", default=None,
                   help="access token required beyond loopback (default: $OBEYED_TOKEN, else generated and "
                        "printed once)")
    p.add_argument("--allow-host", action="append", default=None, metavar="NAME",
                   help="another Host name the server answers to (repeatable; loopback names and the bound "
                        "host always are)")


def _add_scene_rate_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene-rate", default=None, choices=tuple(SCENE_RATES), metavar="RATE",
                   help=f'the "3D view rate" while a policy runs: {", ".join(map(repr, SCENE_RATES))} (default '
                        f'{DEFAULT_SCENE_RATE!r}; {SOFTWARE_SCENE_RATE!r} when the studio serves this machine only '
                        f'and renders on the CPU, where the browser draws WebGL in software)')


def register(commands: Commands) -> None:
    p = commands.add("studio", cmd_studio,
                     help="the studio: live grounding, teleop, recording, rollouts, mask correction")
    p.add_argument("--host", default="127.0.0.1",
                   help="bind address (default 127.0.0.1: this machine only; any other needs --insecure)")
    p.add_argument("--port", type=int, default=8080, help="the viser UI; the web API listens on port + 1")
    p.add_argument("--insecure", action="store_true",
                   help="allow --host beyond loopback although the viser UI port cannot check a token "
                        "(the web API still requires it)")
    _add_access_args(p)
    p.add_argument("--api-port", type=int, default=None)
    p.add_argument("--vlm", default="oracle", help="oracle (sim oracle) | openai:URL[#model] | hf:PATH")
    p.add_argument("--policy", default="expert", help="expert | grounded-geometric | openpi:HOST:PORT")
    p.add_argument("--episodes", default="episodes", help="where every episode is recorded (MCAP)")
    p.add_argument("--dataset", default=None,
                   help="a LeRobot dataset folder (v2.1 / v3.0) or .mcap recording listed in the Rollouts tab")
    p.add_argument("--eval-dir", default=None,
                   help="folder of `obeyed eval paper` reports the Evaluation tab lists (default: `evaluations` "
                        "beside --episodes)")
    p.add_argument("--size", default="360x270",
                   help="sim camera resolution WxH (360x270 keeps the live view at 10 Hz on 2 CPU cores)")
    _add_scene_rate_arg(p)

    p = commands.add("studio", cmd_bench_studio, group="bench",
                     help="live stream update rate per view in a real headless Chromium")
    p.add_argument("--size", default="360x270")
    p.add_argument("--windows", type=int, default=3)
    p.add_argument("--seconds", type=float, default=5.0)
    _add_scene_rate_arg(p)
    p.add_argument("--layout", default=DEFAULT_LAYOUT, choices=LAYOUTS, metavar="LAYOUT",
                   help=f'the camera layout during the run: {", ".join(map(repr, LAYOUTS))} (default '
                        f'{DEFAULT_LAYOUT!r}, the studio\'s)')

    p = commands.add("grounding", cmd_serve_grounding, group="serve",
                     help="the grounding module as an HTTP service (OpenAPI at /docs)")
    p.add_argument("--host", default="127.0.0.1",
                   help="bind address (default 127.0.0.1; any other requires the access token)")
    p.add_argument("--port", type=int, default=8090)
    _add_access_args(p)
    common.add_grounder_args(p)
    p.set_defaults(segmenter="tabletop", depth="sensor")
