"""`obeyed eval segmentation`: a segmenter's proposals against ground truth, per view."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands

#: Columns of the stderr table: (summary key, header).
_COLUMNS = (("frames", "frames"), ("ap", "AP"), ("ap50", "AP50"), ("ap75", "AP75"),
            ("ap_robot_arm", "AP arm"), ("ap_object", "AP obj"), ("recall_objects_iou50", "recall@.5"),
            ("over_segmented", "over-seg"), ("under_segmented", "under-seg"), ("ms_per_frame_median", "ms/frame"))


def cmd_eval_segmentation(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from obeyed_core.eval.segmentation import SegEvalConfig, evaluate_recorded, evaluate_rollouts
    from obeyed_core.segment import make_segmenter

    if (args.scenario is None) == (args.episodes_dir is None):
        raise common.CliError("give either --scenario (sim rollouts) or --episodes-dir DIR (recorded episodes)")
    if args.every_n < 1:
        raise common.CliError(f"--every-n must be >= 1, got {args.every_n}")
    config = SegEvalConfig(every_n=args.every_n, views=tuple(args.views))
    segmenter = make_segmenter(args.segmenter)  # a bad spec or weights file fails before any rendering
    if args.episodes_dir is not None:
        folder = Path(args.episodes_dir)
        if not folder.is_dir():
            raise common.CliError(f"--episodes-dir {folder}: no such folder")
        with tqdm(desc=f"eval segmentation ({args.segmenter})", unit="frame", file=sys.stderr) as bar:
            def progress(done: int, total: int) -> None:
                bar.total = total
                bar.update(done - bar.n)

            report = evaluate_recorded(folder, segmenter, config, progress=progress)
    else:
        world = common.world(args)
        scenarios = [common.scenario(args, args.seed + i) for i in range(args.episodes)]
        with tqdm(desc=f"eval segmentation {args.scenario} ({args.segmenter})", unit="frame",
                  total=len(scenarios) * (args.max_steps + args.every_n - 1) // args.every_n,
                  file=sys.stderr) as bar:
            report = evaluate_rollouts(world, scenarios, segmenter, config, max_steps=args.max_steps,
                                       progress=lambda done: bar.update(done - bar.n))
    report.segmenter = args.segmenter  # the spec as given, e.g. yolo:runs/best.pt
    summary = report.summary()
    if args.coco_out:
        summary["coco_out"] = _write_coco(Path(args.coco_out), report)
    _print_table(summary)
    common.json_line(summary)
    return 0


def _write_coco(out: Path, report) -> dict[str, dict[str, str]]:  # noqa: ANN001
    """Per view, the ground truth as a COCO document and the proposals as a COCO results list."""
    from obeyed_core.atomic import write_json

    files = {}
    for v, ev in report.views.items():
        doc, dt = ev.coco()
        gt_path, dt_path = out / f"{v}_ground_truth.json", out / f"{v}_results.json"
        write_json(gt_path, doc)
        write_json(dt_path, dt)
        files[v] = {"ground_truth": str(gt_path), "results": str(dt_path)}
    return files


def _print_table(summary: dict[str, Any]) -> None:
    from rich.table import Table

    table = Table(title=f"eval segmentation: {summary['segmenter']} on {summary['source']}")
    table.add_column("view")
    for _, header in _COLUMNS:
        table.add_column(header, justify="right")
    for view, s in summary["views"].items():
        table.add_row(view, *(_cell(s.get(k)) for k, _ in _COLUMNS))
    from rich.console import Console

    Console(stderr=True, width=max(140, common.stderr_console().width)).print(table)  # never cut a figure


def _cell(v: object) -> str:
    if v is None:
        return "-"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def register(commands: Commands) -> None:
    p = commands.add("segmentation", cmd_eval_segmentation, group="eval",
                     help="segmentation proposals against ground truth: COCO mask AP per view, recall, "
                          "over- and under-segmentation, ms per frame")
    p.add_argument("--segmenter", default="sim", help="sim | tabletop | yolo:PATH")
    p.add_argument("--episodes-dir", default=None, metavar="DIR",
                   help="recorded episodes (operator corrections are the ground truth where saved)")
    p.add_argument("--scenario", default=None, choices=common.SCENARIOS, help="sim rollouts of this protocol")
    p.add_argument("--k", type=int, default=None, help="distractor count (distractors: 0, 1, 4, 7)")
    p.add_argument("--background", default=None,
                   help="background: tablecloth, backdrop, papers, tablecloth+backdrop")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--size", default="720x540", help="camera resolution WxH (default 720x540)")
    p.add_argument("--shader", default="minimal", choices=["minimal", "default"])
    p.add_argument("--every-n", type=int, default=10, help="evaluate every n-th step (default 10)")
    p.add_argument("--views", nargs="+", default=["base", "wrist"], choices=["base", "wrist"])
    p.add_argument("--coco-out", default=None, metavar="DIR",
                   help="also write each view's ground truth and proposals as COCO json (to check with "
                        "pycocotools)")
