"""`obeyed export seg`, `obeyed export lerobot`, `obeyed train seg`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def cmd_export_seg(args: argparse.Namespace) -> int:
    from obeyed_core.export.seg import export_seg

    rep = export_seg(args.episodes, args.out, fmt=args.format, val_fraction=args.val_fraction,
                     classes=args.classes, reviewed_only=args.reviewed_only, views=tuple(args.views),
                     every_n=args.every_n, seed=args.seed, overwrite=args.overwrite, coco_masks=args.coco_masks,
                     yolo_parts=args.yolo_parts)
    print(rep.text(), file=sys.stderr)
    common.json_line(rep.to_json())
    return 0


def cmd_train_seg(args: argparse.Namespace) -> int:
    from obeyed_core.train import train_seg

    try:
        res = train_seg(args.data, model=args.model, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
                        workers=args.workers, optimizer=args.optimizer, device=args.device,
                        project=args.project, name=args.name, resume=args.resume, hours=args.hours,
                        cache=args.cache, patience=args.patience, lr0=args.lr0, nbs=args.nbs)
    except KeyboardInterrupt:
        print(f"obeyed: interrupted; continue with the same --project / --name and --resume "
              f"({args.project / args.name / 'weights' / 'last.pt'})", file=sys.stderr)
        return 130
    common.json_line({"save_dir": str(res.save_dir), "best": str(res.best) if res.best else None,
                      "last": str(res.last) if res.last else None,
                      "model_card": str(res.card) if res.card else None,
                      "mask_mAP50": res.metrics.get("metrics/mAP50(M)"),
                      "mask_mAP50_95": res.metrics.get("metrics/mAP50-95(M)")})
    return 0


def cmd_export_lerobot(args: argparse.Namespace) -> int:
    from obeyed_core.export.lerobot import export_lerobot

    rep = export_lerobot(args.episodes, args.out, views=args.views, fps=args.fps, repo_id=args.repo_id,
                         robot_type=args.robot_type, video_codec=args.video_codec, overwrite=args.overwrite,
                         progress=not args.no_progress)
    common.json_line({"out": str(rep.out), "episodes": len(rep.episodes), "frames": rep.total_frames,
                      "skipped": len(rep.skipped), "video_keys": list(rep.video_keys), "codec": rep.codec})
    return 0


def register(commands: Commands) -> None:
    p = commands.add("seg", cmd_export_seg, group="export",
                     help="segmentation training data (YOLO-seg / COCO), corrections applied")
    p.add_argument("--episodes", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--format", choices=["yolo", "coco"], default="yolo")
    p.add_argument("--val-fraction", type=float, default=0.2)
    p.add_argument("--classes", choices=["two", "names"], default="two",
                   help="two: robot_arm / object (the paper's); names: one class per object name")
    p.add_argument("--reviewed-only", action="store_true", help="only frames an operator accepted")
    p.add_argument("--every-n", type=int, default=1, help="keep every n-th frame (plus every edited one)")
    p.add_argument("--views", nargs="+", choices=["base", "wrist"], default=["base", "wrist"])
    p.add_argument("--seed", type=int, default=0, help="seed of the train / val split by episode")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier export in --out")
    p.add_argument("--coco-masks", choices=["rle", "polygons"], default="rle")
    p.add_argument("--yolo-parts", choices=["join", "split"], default="join",
                   help="a multi-part mask as one row (join, as ultralytics' converter) or one row per part")

    p = commands.add("lerobot", cmd_export_lerobot, group="export",
                     help="LeRobot dataset format v2.1 (what openpi fine-tunes on)")
    p.add_argument("--episodes", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--views", default="grounded", choices=["grounded", "raw", "both"])
    p.add_argument("--fps", type=int, default=10)
    p.add_argument("--repo-id", default="local/obeyed")
    p.add_argument("--robot-type", default="ur10e")
    p.add_argument("--video-codec", default="auto", help="auto (AV1 via libsvtav1, else H.264) | av1 | h264 | hevc")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")

    p = commands.add("seg", cmd_train_seg, group="train",
                     help="train YOLO11-seg on an export (optional `yolo` extra, AGPL-3.0)")
    p.add_argument("--data", required=True, type=Path, help="an export folder or its data.yaml")
    p.add_argument("--model", default=None,
                   help="a .yaml (random init) or a local .pt to fine-tune (default: yolo11l-seg.yaml on a GPU, "
                        "yolo11n-seg.yaml on CPU)")
    p.add_argument("--epochs", type=int, default=None, help="default 5 on a GPU (the paper's), 30 on CPU")
    p.add_argument("--imgsz", type=int, default=None, help="default 960 on a GPU (the paper's), 416 on CPU")
    p.add_argument("--batch", type=int, default=None, help="default 16 on a GPU (the paper's), 8 on CPU")
    p.add_argument("--hours", type=float, default=None,
                   help="time budget: ultralytics fits the epoch count to it (overrides --epochs)")
    p.add_argument("--workers", type=int, default=None, help="data loader workers (default 8 GPU, 2 CPU)")
    p.add_argument("--optimizer", default=None, help="default AdamW")
    p.add_argument("--lr0", type=float, default=None, help="initial learning rate (default 0.01 GPU, 0.002 CPU)")
    p.add_argument("--nbs", type=int, default=None,
                   help="nominal batch size gradients are accumulated to (default 64 GPU; CPU: --batch, i.e. "
                        "a step per batch)")
    p.add_argument("--cache", choices=["ram", "disk", "none"], default=None,
                   help="keep decoded images in RAM / on disk (default none GPU, ram CPU)")
    p.add_argument("--patience", type=int, default=None,
                   help="stop after this many epochs without a better val fitness (0: never; default 100)")
    p.add_argument("--device", default="auto", help="auto (first GPU, else cpu) | cpu | 0 | 0,1 ...")
    p.add_argument("--project", type=Path, default=Path("runs/seg"))
    p.add_argument("--name", default="train")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted run in --project/--name from its weights/last.pt")
