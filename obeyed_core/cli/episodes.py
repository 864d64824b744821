"""`obeyed episodes list`, `obeyed episodes check`, `obeyed bench record`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands

if TYPE_CHECKING:
    from obeyed_core.record.catalog import EpisodeSummary


def cmd_episodes_list(args: argparse.Namespace) -> int:
    from rich.table import Table

    from obeyed_core.record.catalog import list_episodes

    if not Path(args.dir).is_dir():
        raise common.CliError(f"{args.dir}: no such folder of episodes")
    eps = list_episodes(Path(args.dir))
    t = Table(title=f"episodes in {args.dir}")
    for col in ("name", "status", "protocol", "k", "seed", "policy", "frames", "s", "outcome", "MB"):
        t.add_column(col)
    for e in eps:
        out = e.outcome or {}
        verdict = ("abstained" if out.get("abstained") else "success" if out.get("success") else "failure") if out else "-"
        t.add_row(e.name, e.status, str(e.protocol or ""), str(e.k if e.k is not None else ""),
                  str(e.seed if e.seed is not None else ""), str(e.policy or ""), str(e.frames),
                  f"{e.duration_s:.1f}", verdict, f"{e.size_mb:.1f}")
    common.stderr_console().print(t)
    common.json_line(catalog_counts(args.dir, eps))
    return 0


def catalog_counts(folder: str, eps: list[EpisodeSummary]) -> dict[str, Any]:
    """The JSON line of `episodes list`: a count for every status (they sum to `episodes`), and each
    unreadable ("corrupt") file by name with the reason, so a damaged recording is never silently missing."""
    from typing import get_args

    from obeyed_core.record.catalog import Status

    counts = {s: sum(e.status == s for e in eps) for s in get_args(Status)}
    corrupt = [{"name": e.name, "error": e.error} for e in eps if e.status == "corrupt"]
    return {"dir": folder, "episodes": len(eps), **counts, "corrupt_files": corrupt}


def cmd_episodes_check(args: argparse.Namespace) -> int:
    from obeyed_core.record.catalog import check_episode

    if not Path(args.file).is_file():
        raise common.CliError(f"{args.file}: no such episode file (.mcap or .mcap.part)")
    report = check_episode(Path(args.file), recover=args.recover)
    print(report.text())
    return 0 if report.ok or report.recovered else 1


def cmd_bench_record(args: argparse.Namespace) -> int:
    from obeyed_core.record.bench import bench_record, print_record_table

    if not 1 <= args.steps <= 200 or not 1 <= args.repeats <= 20:
        raise common.CliError("--steps must lie in 1..200 and --repeats in 1..20")
    sizes = [common.parse_size(s) for s in args.sizes.split(",")]
    res = bench_record(sizes=sizes, n=args.steps, repeats=args.repeats)
    print_record_table(res, common.stderr_console())
    common.json_line({"step_ms": {size: ms["step (add_step)"] for size, ms in res["ms"].items()}, **res})
    return 0


def register(commands: Commands) -> None:
    p = commands.add("list", cmd_episodes_list, group="episodes", help="the catalog of a folder of episodes")
    p.add_argument("dir", nargs="?", default="episodes")
    p = commands.add("check", cmd_episodes_check, group="episodes",
                     help="validate an episode file; --recover rebuilds what a crash left")
    p.add_argument("file")
    p.add_argument("--recover", action="store_true", help="write a valid .mcap from a crashed .mcap.part")

    p = commands.add("record", cmd_bench_record, group="bench",
                     help="CPU ms of recording one step of both views, per encoding stage (medians)")
    p.add_argument("--sizes", default="360x270,720x540")
    p.add_argument("--steps", type=int, default=8, help="grounded expert steps per size")
    p.add_argument("--repeats", type=int, default=3, help="times each step is encoded")
