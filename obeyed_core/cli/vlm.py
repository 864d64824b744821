"""`obeyed bench parse`: the VLM answer parser's time on long degenerate answers."""

from __future__ import annotations

import argparse

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def cmd_bench_parse(args: argparse.Namespace) -> int:
    from obeyed_core.vlm.parse_bench import bench_parse, print_parse_table

    if not 1 <= args.chars <= 1_000_000 or not 1 <= args.repeats <= 1000:
        raise common.CliError("--chars must lie in 1..1000000 and --repeats in 1..1000")
    res = bench_parse(chars=args.chars, repeats=args.repeats)
    print_parse_table(res, common.stderr_console())
    common.json_line({"chars": res["chars"], "worst_ms": res["worst_ms"]})
    return 0


def register(commands: Commands) -> None:
    p = commands.add("parse", cmd_bench_parse, group="bench",
                     help="VLM answer parser time on long degenerate answers (median ms per input)")
    p.add_argument("--chars", type=int, default=50_000)
    p.add_argument("--repeats", type=int, default=5)
