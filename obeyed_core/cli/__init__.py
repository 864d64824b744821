"""`obeyed …`: the command line. Each subcommand imports what it needs, so `obeyed --help` stays fast.

Contracts other tools rely on: a command that reports a result prints one JSON object as its last stdout
line; progress bars and tables go to stderr; a bad command line or bad input ends in one `obeyed: error:`
line and a non-zero exit, never a traceback.

Commands live in one module per area (`sim`, `episodes`, `grounding`, `data`, `doctor`); the studio's
commands come from the `app` package through the `obeyed.commands` entry-point group, so the library never
imports the app.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from importlib.metadata import entry_points

from obeyed_core.cli.common import CliError
from obeyed_core.cli.registry import Commands

#: The library's own command modules, in the order `obeyed --help` lists them.
MODULES = ("doctor", "sim", "grounding", "episodes", "data", "vlm")
PLUGIN_GROUP = "obeyed.commands"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="obeyed", description=__doc__.splitlines()[0])
    commands = Commands(parser)
    for name in MODULES:
        importlib.import_module(f"obeyed_core.cli.{name}").register(commands)
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        ep.load()(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (CliError, ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, PermissionError) as e:
        print(f"obeyed: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
