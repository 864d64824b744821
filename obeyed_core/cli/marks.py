"""`obeyed bench marks`: set-of-mark drawing time on sim proposals (the studio's display layers)."""

from __future__ import annotations

import argparse

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def cmd_bench_marks(args: argparse.Namespace) -> int:
    from obeyed_core.marks_bench import bench_marks, print_marks_table

    if not 1 <= args.n <= 10_000:
        raise common.CliError("--n must lie in 1..10000")
    sizes = [common.parse_size(s) for s in args.sizes.split(",")]
    res = bench_marks(sizes=sizes, n=args.n)
    print_marks_table(res, common.stderr_console())
    common.json_line(res)
    return 0


def register(commands: Commands) -> None:
    p = commands.add("marks", cmd_bench_marks, group="bench",
                     help="set-of-mark overlay and label placement time per view (median ms)")
    p.add_argument("--sizes", default="360x270,720x540")
    p.add_argument("--n", type=int, default=30, help="timed repeats over the captured frames")
