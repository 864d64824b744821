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
import errno
import importlib
import sys
from importlib.metadata import entry_points
from typing import NoReturn

from obeyed_core.cli.common import CliError
from obeyed_core.cli.registry import Commands

#: The library's own command modules, in the order `obeyed --help` lists them.
MODULES = (
    "doctor", "sim", "grounding", "evaluation", "paper", "episodes", "data", "datasets", "vlm", "marks",
)
PLUGIN_GROUP = "obeyed.commands"


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's one error line: `obeyed: error: <command>: <what>` (exit 2), usage to stderr."""

    def error(self, message: str) -> NoReturn:
        self.print_usage(sys.stderr)
        where = self.prog.removeprefix("obeyed").strip()
        self.exit(2, f"obeyed: error: {where + ': ' if where else ''}{message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="obeyed", description=__doc__.splitlines()[0])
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
    except (CliError, ValueError, OSError) as e:  # OSError: missing files, busy ports, a full disk, ...
        _close_progress_bars()
        print(f"obeyed: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as e:  # a failure caused by the system (e.g. a background writer's full disk)
        cause = _os_error_in_chain(e)
        if cause is None:
            raise
        _close_progress_bars()
        print(f"obeyed: error: {_one_line(e)}: {_one_line(cause)}", file=sys.stderr)
        return 1


def _close_progress_bars() -> None:
    """End open tqdm bars with their newline, so the error line starts a line of its own."""
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ()) or ()):
        bar.close()


def _os_error_in_chain(e: BaseException) -> OSError | None:
    seen: set[int] = set()
    cur: BaseException | None = e
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, OSError):
            return cur
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return None


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    if isinstance(e, OSError) and e.errno == errno.ENOSPC:
        text += (" (the disk is full: free space and run again; a recording cut short stays as *.mcap.part, "
                 "`obeyed episodes check --recover FILE.mcap.part` makes it a valid file)")
    return text


if __name__ == "__main__":
    sys.exit(main())
