"""`obeyed eval paper` (the paper's evaluation grid, resumable) and `obeyed eval report` (re-render a report)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def _split(text: str) -> tuple[str, ...]:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    if not items:
        raise common.CliError(f"expected a comma-separated list, got {text!r}")
    return items


def paper_config(args: argparse.Namespace):  # noqa: ANN201 - the eval modules are imported lazily
    from obeyed_core.eval.paper import PaperConfig
    from obeyed_core.eval.protocols import parse_groups

    if args.workers is not None and args.workers < 0:
        raise common.CliError(f"--workers must be >= 0, got {args.workers}")
    policies = _split(args.policy)
    for p in policies:
        if p not in ("expert", "grounded-geometric") and not p.startswith("openpi:"):
            raise common.CliError(f"--policy {p!r}: expected expert, grounded-geometric or openpi:HOST:PORT")
    return PaperConfig(out=Path(args.out), episodes=args.episodes, policies=policies,
                       segmenters=_split(args.segmenter), vlm=args.vlm, groups=parse_groups(args.protocols),
                       base_seed=args.seed, size=common.parse_size(args.size), shader=args.shader,
                       max_steps=args.max_steps, crossview=args.crossview, limit=args.limit,
                       workers=args.workers or 0, ray_address=args.ray)


def cmd_eval_paper(args: argparse.Namespace) -> int:
    from obeyed_core.eval.paper import run_paper
    from obeyed_core.eval.report import render_report

    cfg = paper_config(args)
    try:
        run = run_paper(cfg, world=common.world(args) if cfg.workers == 0 and cfg.ray_address is None else None)
    except RuntimeError as e:  # Ray missing or not reachable
        raise common.CliError(str(e)) from None
    paths = render_report(cfg.out)
    for job, err in run.failed:
        print(f"episode {job} raised: {err}", file=sys.stderr)
    print(f"report: {paths['html']} ({run.ran} episodes run, {run.skipped} reused, {run.remaining} left"
          f"{', ' + str(len(run.failed)) + ' raised' if run.failed else ''})", file=sys.stderr)
    common.json_line({"out": str(cfg.out), "results": str(run.results), "report": str(paths["html"]),
                      "markdown": str(paths["markdown"]), "ran": run.ran, "skipped": run.skipped,
                      "remaining": run.remaining, "errors": len(run.failed), "backend": run.backend})
    return 1 if run.failed else 0


def cmd_eval_report(args: argparse.Namespace) -> int:
    from obeyed_core.eval.report import render_report

    paths = render_report(Path(args.dir))
    print(f"report: {paths['html']}", file=sys.stderr)
    common.json_line({k: str(v) for k, v in paths.items()})
    return 0


def register(commands: Commands) -> None:
    p = commands.add("paper", cmd_eval_paper, group="eval",
                     help="the paper's evaluation: every protocol, policy, ablation mode and segmenter; resumable")
    p.add_argument("--out", required=True, help="results folder (episodes, recordings, results.json, report)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per cell (default 5; the paper runs 50-100)")
    p.add_argument("--policy", default="expert,grounded-geometric",
                   help="comma-separated: expert, grounded-geometric, openpi:HOST:PORT")
    p.add_argument("--segmenter", default="sim", help="comma-separated: sim, tabletop, yolo:PATH")
    p.add_argument("--vlm", default="oracle", help="oracle (sim oracle) | openai:URL[#model] | hf:PATH")
    p.add_argument("--protocols", default="all",
                   help="comma-separated groups: distractors, absent, spatial, unseen, background, ablation, "
                        "grounding, runtime (default all)")
    p.add_argument("--seed", type=int, default=0, help="base seed of the seed scheme (default 0)")
    p.add_argument("--size", default="360x270", help="camera resolution WxH (default 360x270)")
    p.add_argument("--shader", default="minimal", choices=["minimal", "default"])
    p.add_argument("--max-steps", type=int, default=300)
    common.add_crossview_arg(p)
    p.add_argument("--limit", type=int, default=None, help="run at most N episodes now (a quick smoke run); "
                                                           "the next run continues")
    par = p.add_mutually_exclusive_group()
    par.add_argument("--workers", type=int, default=None, help="local worker processes (default 0: this process)")
    par.add_argument("--ray", default=None, metavar="ADDRESS",
                     help="run episodes as Ray tasks: local | auto | HOST:PORT | ray://HOST:PORT")

    p = commands.add("report", cmd_eval_report, group="eval",
                     help="re-render report.html / report.md / plots from a results folder's results.json")
    p.add_argument("dir", help="the --out folder of `obeyed eval paper`")
