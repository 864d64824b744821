"""What several command modules share: the JSON last line, the stderr console, and the common flags."""

from __future__ import annotations

import argparse
import json
import socket
import sys
from typing import Any

SCENARIOS = ("distractors", "absent", "spatial", "unseen", "background")
MODES = ("full", "single-stage", "rgb-only", "single-stage-rgb", "none")


class CliError(Exception):
    """A user error a command reports as one line (`obeyed: error: …`) with exit status 2."""


def json_line(obj: dict[str, Any]) -> None:
    """The last stdout line of a command that reports a result."""
    sys.stdout.flush()
    print(json.dumps(obj), flush=True)


def stderr_console():  # noqa: ANN201 - rich is imported lazily
    from rich.console import Console

    return Console(stderr=True)


def parse_size(text: str) -> tuple[int, int]:
    """"720x540" -> (720, 540); anything else is a CliError naming the expected form."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise CliError(f"size {text!r}: expected WIDTHxHEIGHT, e.g. 720x540") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise CliError(f"size {text!r}: width and height must lie in 16..4096")
    return w, h


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (episode, cycle and step counts)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be at least 1")
    return n


def check_port(host: str, port: int, what: str) -> None:
    """A CliError unless `port` is in 1..65535 and free on `host`: checked before a server starts, because
    a server thread that dies on a bad port leaves the process running with nothing to serve."""
    if not 1 <= port <= 65535:
        raise CliError(f"{what} port {port}: must lie in 1..65535")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            raise CliError(f"{what}: cannot listen on {host}:{port} ({e.strerror or e}); "
                           f"choose another port or stop what is using it") from None


def world(args: argparse.Namespace):  # noqa: ANN201 - SAPIEN is imported lazily
    """The sim world a command renders in (tests replace this with their shared world)."""
    from obeyed_core.sim.world import SimWorld, WorldConfig

    w, h = parse_size(args.size)
    return SimWorld(WorldConfig(width=w, height=h, shader=args.shader))


def scenario(args: argparse.Namespace, seed: int):  # noqa: ANN201
    from obeyed_core.sim.scenarios import sample_scenario

    return sample_scenario(args.scenario, k=args.k, background=args.background, seed=seed)


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, choices=SCENARIOS)
    p.add_argument("--k", type=int, default=None, help="distractor count (distractors: 0, 1, 4, 7)")
    p.add_argument("--background", default=None,
                   help="background: tablecloth, backdrop, papers, tablecloth+backdrop")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="720x540", help="camera resolution WxH (default 720x540)")
    p.add_argument("--shader", default="minimal", choices=["minimal", "default"])


def add_crossview_arg(p: argparse.ArgumentParser) -> None:
    """`--crossview`, defaulting to the library's DEFAULT_CROSSVIEW in every command that has it."""
    from obeyed_core.crossview import CROSSVIEWS, DEFAULT_CROSSVIEW

    p.add_argument("--crossview", default=DEFAULT_CROSSVIEW, choices=CROSSVIEWS,
                   help=f"wrist-view matcher (default {DEFAULT_CROSSVIEW}: the paper's VLM prompt; geometric "
                        "projects the base selection with depth, no VLM call)")


def add_grounder_args(p: argparse.ArgumentParser, *, depth: bool = True) -> None:
    """The flags of a GrounderSpec (read back by `grounder_spec`); one set of defaults for every command.

    `depth=False` for commands whose depth always comes from the sim (`sim demo`)."""
    p.add_argument("--vlm", default="oracle", help="oracle (sim oracle) | openai:URL[#model] | hf:PATH")
    p.add_argument("--segmenter", default="sim", help="sim | tabletop | yolo:PATH")
    if depth:
        p.add_argument("--depth", default="sim", help="sim | sensor | depth-anything:PATH")
    p.add_argument("--mode", default="full", choices=MODES)
    add_crossview_arg(p)
    p.add_argument("--language", default="vlm", choices=["vlm", "rules"],
                   help="instruction parsing by the VLM or by the rule parser for the paper's templates")


def grounder_config(args: argparse.Namespace):  # noqa: ANN201
    """The GrounderConfig of `add_grounder_args`' flags (`--ungated` where a command has it)."""
    from obeyed_core.pipeline import GrounderConfig

    return GrounderConfig(mode=args.mode, crossview=args.crossview, language=args.language,
                          gated=not getattr(args, "ungated", False))


def grounder_spec(args: argparse.Namespace):  # noqa: ANN201
    """The GrounderSpec of `add_grounder_args`' flags; a mode or matcher it cannot use is a CliError."""
    from obeyed_core.pipeline import GrounderSpec

    spec = GrounderSpec(segmenter=args.segmenter, vlm=args.vlm, depth=getattr(args, "depth", "sim"),
                        config=grounder_config(args))
    try:
        spec.config.check()
    except ValueError as e:
        raise CliError(str(e)) from None
    return spec
