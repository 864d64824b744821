"""How command modules add themselves to `obeyed`: a parser for each command, grouped under nouns.

Each module of this package, and each installed plugin (the `obeyed.commands` entry-point group, which is
how the studio in `app/` adds `obeyed studio` without the library importing it), has a
`register(commands: Commands)` function that adds its commands here.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

#: The command groups, with their help; a group appears when its first command registers.
GROUPS: dict[str, str] = {
    "sim": "the SAPIEN UR10e tabletop world",
    "bench": "benchmarks that print a table of medians",
    "episodes": "recorded MCAP episodes",
    "dataset": "your own robot data: LeRobot datasets and other tools' MCAP recordings",
    "export": "training data from recorded episodes",
    "train": "fine-tuning",
    "eval": "evaluations against the sim's ground truth",
    "serve": "HTTP services",
}

Handler = Callable[[argparse.Namespace], int]


class Commands:
    """The `obeyed` command tree; `add` one command, optionally under a group noun."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self._root = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
        self._groups: dict[str, argparse._SubParsersAction] = {}

    def add(self, name: str, handler: Handler, *, help: str, group: str | None = None) -> argparse.ArgumentParser:  # noqa: A002
        parent = self._root if group is None else self._group(group)
        p = parent.add_parser(name, help=help, description=help)
        p.set_defaults(func=handler)
        return p

    def _group(self, name: str) -> argparse._SubParsersAction:
        if name not in self._groups:
            if name not in GROUPS:
                raise ValueError(f"unknown command group {name!r}; known: {', '.join(GROUPS)}")
            p = self._root.add_parser(name, help=GROUPS[name], description=GROUPS[name])
            self._groups[name] = p.add_subparsers(dest=name, required=True, metavar="COMMAND")
        return self._groups[name]
