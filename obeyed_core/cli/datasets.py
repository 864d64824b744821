"""`obeyed dataset info|stats|map|flag|ground`: LeRobot datasets (v2.1 / v3.0) and other tools' MCAPs."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def _open(args: argparse.Namespace):  # noqa: ANN202 - the dataset classes are imported lazily
    from obeyed_core.datasets.catalog import open_dataset

    return open_dataset(Path(args.path), sidecar=args.sidecar)


def _summary(ds: Any) -> dict[str, Any]:
    rows = ds.episodes()
    return {"path": str(getattr(ds, "root", getattr(ds, "path", ""))), "kind": ds.kind, "episodes": len(rows),
            "frames": sum(r.frames for r in rows), "fps": ds.fps, "cameras": ds.cameras,
            "mapping": ds.mapping.to_json(), "sidecar": str(ds.sidecar.path)}


def cmd_info(args: argparse.Namespace) -> int:
    from rich.table import Table

    ds = _open(args)
    rows = ds.episodes()
    t = Table(title=f"{ds.name} ({ds.kind}, {ds.fps:g} fps)")
    for col in ("episode", "frames", "s", "task", "flag", "note"):
        t.add_column(col)
    for r in rows:
        t.add_row(str(r.index), str(r.frames), f"{r.duration_s:.1f}", r.task, r.flag, r.note)
    con = common.stderr_console()
    con.print(t)
    con.print(f"cameras: {', '.join(ds.cameras)}\nmapping: {ds.mapping.describe()}\nsidecar: {ds.sidecar.path}")
    common.json_line(_summary(ds))
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from rich.table import Table

    from obeyed_core.datasets.catalog import stats_of
    from obeyed_core.datasets.stats import StatsConfig

    ds = _open(args)
    st = stats_of(ds, StatsConfig(still_ratio=args.still_ratio, jerky_ratio=args.jerky_ratio))
    t = Table(title=f"{ds.name}: motion and jerk from the actions")
    for col in ("episode", "frames", "s", "motion/step", "jerk p95", "still", "jerky", "task"):
        t.add_column(col)
    for e in st.episodes:
        t.add_row(str(e.index), str(e.frames), f"{e.duration_s:.1f}", f"{e.motion:.4g}", f"{e.jerk:.4g}",
                  "STILL" if e.still else "", "JERKY" if e.jerky else "", e.task)
    con = common.stderr_console()
    con.print(t)
    ln = st.lengths
    con.print(f"lengths: min {ln['min']:.0f}, median {ln['median']:.0f}, max {ln['max']:.0f}; still: {st.still}; "
              f"jerky: {st.jerky} (still < {st.config.still_ratio} x median motion, jerky > "
              f"{st.config.jerky_ratio} x median jerk)")
    common.json_line({"path": args.path, **st.to_json()})
    return 0


def _ints(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise common.CliError(f"--joints {text!r}: expected comma-separated dimension numbers, e.g. 0,1,2,3,4,5") from None


def cmd_map(args: argparse.Namespace) -> int:
    ds = _open(args)
    depth = dict(ds.mapping.depth)
    for view in ("base", "wrist"):
        if (d := getattr(args, f"depth_{view}")) is not None:
            depth[view] = d
    m = ds.mapping.edited(base=args.base, wrist=args.wrist, state=args.state, action=args.action,
                          joints=_ints(args.joints), gripper=args.gripper, calibration=args.calibration, depth=depth)
    if args.calibration:
        from obeyed_core.datasets.calibration import Calibration

        Calibration.load(args.calibration)  # refuse a file that does not parse before saving its path
    ds.save_mapping(m)
    common.stderr_console().print(f"mapping saved to {ds.sidecar.path}: {m.describe()}")
    common.json_line({"sidecar": str(ds.sidecar.path), "mapping": m.to_json()})
    return 0


def cmd_flag(args: argparse.Namespace) -> int:
    ds = _open(args)
    if args.episode not in {r.index for r in ds.episodes()}:
        raise common.CliError(f"no episode {args.episode} in {args.path}; `obeyed dataset info` lists them")
    e = ds.sidecar.set_episode(args.episode, flag=args.flag, note=args.note)
    common.json_line({"episode": args.episode, **e, "sidecar": str(ds.sidecar.path)})
    return 0


def cmd_ground(args: argparse.Namespace) -> int:
    from obeyed_core.datasets.ground import ground_dataset

    cfg = common.grounder_config(argparse.Namespace(**{**vars(args), "crossview": "vlm"}))
    rep = ground_dataset(Path(args.path), Path(args.out), segmenter=args.segmenter, vlm=args.vlm, depth=args.depth,
                         crossview=args.crossview, config=cfg, workers=args.workers, ray_address=args.ray,
                         fmt=args.format, views=args.views, sidecar=args.sidecar, overwrite=args.overwrite,
                         video_codec=args.video_codec, progress=not args.no_progress, instruction=args.instruction)
    common.json_line(rep.to_json())
    return 0


def register(commands: Commands) -> None:
    def base(name: str, handler: Any, help: str) -> argparse.ArgumentParser:  # noqa: A002
        p = commands.add(name, handler, group="dataset", help=help)
        p.add_argument("path", help="a LeRobot dataset folder (v2.1 / v3.0) or an .mcap recording")
        p.add_argument("--sidecar", default=None,
                       help="the mapping / flags file (default: <dataset>.obeyed.json next to the dataset)")
        return p

    base("info", cmd_info, "episodes (length, task, flag), cameras and the view / joint mapping")
    p = base("stats", cmd_stats, "episode lengths; still and jerky episodes found from the actions")
    p.add_argument("--still-ratio", type=float, default=0.1, help="still: motion below this x the median")
    p.add_argument("--jerky-ratio", type=float, default=3.0, help="jerky: jerk above this x the median")
    p = base("map", cmd_map, "set which camera is the base / wrist view and which dimensions are joints / gripper")
    p.add_argument("--base", default=None, help="camera key (LeRobot) or image topic (MCAP) of the base view")
    p.add_argument("--wrist", default=None, help="camera key or image topic of the wrist view")
    p.add_argument("--state", default=None, help="state vector feature (default observation.state)")
    p.add_argument("--action", default=None, help="action vector feature (default action)")
    p.add_argument("--joints", default=None, help="state dimensions that are joints, e.g. 0,1,2,3,4,5")
    p.add_argument("--gripper", type=int, default=None, help="state dimension of the gripper")
    p.add_argument("--depth-base", default=None, help="depth topic of the base view (MCAP)")
    p.add_argument("--depth-wrist", default=None, help="depth topic of the wrist view (MCAP)")
    p.add_argument("--calibration", default=None, help="JSON file with K and T_world_cam per view (see docs)")
    p = base("flag", cmd_flag, "flag an episode (good / bad / review) and note why, beside the data")
    p.add_argument("episode", type=int)
    p.add_argument("--flag", default=None, choices=["", "good", "bad", "review"])
    p.add_argument("--note", default=None)
    p = base("ground", cmd_ground, "ground every frame and write a new LeRobot dataset of grounded views")
    p.add_argument("--out", required=True, help="the new dataset folder (work files go to <out>.work)")
    p.add_argument("--instruction", default=None, help="the task of episodes that record none (MCAP recordings)")
    p.add_argument("--segmenter", required=True, help="yolo:PATH | tabletop (needs metric depth)")
    p.add_argument("--vlm", required=True, help="openai:URL[#model] | hf:PATH")
    p.add_argument("--depth", default=None, help="depth-anything:PATH, or omit to use the dataset's depth")
    p.add_argument("--crossview", default="auto", choices=["auto", "vlm", "geometric"],
                   help="auto: geometric when a calibration gives both views' K and pose, else VLM")
    p.add_argument("--mode", default="full", choices=common.MODES)
    p.add_argument("--language", default="vlm", choices=["vlm", "rules"])
    p.add_argument("--ungated", action="store_true", help="call the VLM every frame")
    p.add_argument("--format", default="same", choices=["same", "v2.1", "v3.0"],
                   help="output format (v2.1 is what openpi's lerobot reads)")
    p.add_argument("--views", default="grounded", choices=["grounded", "both"],
                   help="grounded: camera keys carry grounded views; both: raw kept, <key>_grounded added")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: CPU count; 0 = this one)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="local | auto | HOST:PORT (needs the ray extra)")
    p.add_argument("--video-codec", default="auto", help="auto (AV1, else H.264) | h264 | av1")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
