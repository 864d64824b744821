"""The studio's commands, added to `obeyed` through the `obeyed.commands` entry point (see pyproject.toml):
`obeyed studio`, `obeyed serve grounding`, `obeyed bench studio`. The library never imports this module.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def cmd_studio(args: argparse.Namespace) -> int:
    from app.studio import run_studio

    run_studio(host=args.host, port=args.port, api_port=args.api_port, vlm=args.vlm, policy=args.policy,
               episodes_dir=Path(args.episodes), size=common.parse_size(args.size), block=True,
               dataset=Path(args.dataset) if args.dataset else None)
    return 0


def cmd_bench_studio(args: argparse.Namespace) -> int:
    from app.bench import bench_studio, print_studio_table

    res = bench_studio(size=common.parse_size(args.size), windows=args.windows, seconds=args.seconds)
    print_studio_table(res, common.stderr_console())
    common.json_line({k: res[k] for k in ("base_hz", "wrist_hz", "studio_side_hz", "size")})
    return 0


def cmd_serve_grounding(args: argparse.Namespace) -> int:
    import uvicorn

    from app.grounding_service import create_service

    app = create_service(segmenter=args.segmenter, vlm=args.vlm, depth=args.depth,
                         config=common.grounder_config(args))
    print(f"grounding service on http://{args.host}:{args.port} (docs at /docs, VLM {args.vlm})", file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level="info")
    return 0


def register(commands: Commands) -> None:
    p = commands.add("studio", cmd_studio,
                     help="the studio: live grounding, teleop, recording, rollouts, mask correction")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="the viser UI; the web API listens on port + 1")
    p.add_argument("--api-port", type=int, default=None)
    p.add_argument("--vlm", default="oracle", help="oracle (sim oracle) | openai:URL[#model] | hf:PATH")
    p.add_argument("--policy", default="expert", help="expert | grounded-geometric | openpi:HOST:PORT")
    p.add_argument("--episodes", default="episodes", help="where every episode is recorded (MCAP)")
    p.add_argument("--dataset", default=None,
                   help="a LeRobot dataset folder (v2.1 / v3.0) or .mcap recording listed in the Rollouts tab")
    p.add_argument("--size", default="360x270",
                   help="sim camera resolution WxH (360x270 keeps the live view at 10 Hz on 2 CPU cores)")

    p = commands.add("studio", cmd_bench_studio, group="bench",
                     help="live stream update rate per view in a real headless Chromium")
    p.add_argument("--size", default="360x270")
    p.add_argument("--windows", type=int, default=3)
    p.add_argument("--seconds", type=float, default=5.0)

    p = commands.add("grounding", cmd_serve_grounding, group="serve",
                     help="the grounding module as an HTTP service (OpenAPI at /docs)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8090)
    common.add_grounder_args(p)
    p.set_defaults(segmenter="tabletop", depth="sensor")
