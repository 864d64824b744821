"""`obeyed ground`, `obeyed eval grounding`, `obeyed bench grounding`, `obeyed ground-episodes`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def cmd_ground(args: argparse.Namespace) -> int:
    from obeyed_core.io import write_grounding
    from obeyed_core.sim.scene_io import load_render

    obs, scene = load_render(Path(args.scene))
    instruction = args.instruction or scene.get("instruction") or ""
    if not instruction:
        raise common.CliError("no --instruction given and the scene folder has none")
    grounder = common.grounder_spec(args).build()
    try:
        obs.instruction = instruction
        session = grounder.begin(instruction)
        g = session.step(obs)
        out = write_grounding(Path(args.out), obs, g, raw=session.raw)
    finally:
        grounder.close()
    print(f"wrote {out} ({g.vlm_label}): names={g.names} rejected={g.rejected} {g.reason}", file=sys.stderr)
    return 0


def cmd_eval_grounding(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from obeyed_core.eval.grounding import evaluate
    from obeyed_core.sim.scenarios import sample_scenario

    world = common.world(args)
    scenarios = [sample_scenario(args.scenario, k=args.k, background=args.background, seed=args.seed + i)
                 for i in range(args.episodes)]
    bar = tqdm(total=len(scenarios), desc=f"eval grounding {args.scenario} ({args.segmenter})", file=sys.stderr,
               unit="ep")

    def progress(ep) -> None:  # noqa: ANN001
        bar.update(1)
        med = float(sorted(ep.wrist_ious)[len(ep.wrist_ious) // 2]) if ep.wrist_ious else float("nan")
        tqdm.write(f"seed {ep.seed}: target={ep.target} base_correct={ep.base_correct} "
                   f"base_iou={ep.base_iou:.3f} rejected={ep.rejected} "
                   f"wrist_iou_median={med:.3f} over {len(ep.wrist_ious)} frames vlm_calls={ep.vlm_calls}",
                   file=sys.stderr)

    report = evaluate(world, scenarios, spec=common.grounder_spec(args), max_steps=args.max_steps,
                      progress=progress)
    bar.close()
    summary = report.summary()
    summary["vlm"] = "sim oracle" if args.vlm == "oracle" else args.vlm
    summary["crossview"] = args.crossview
    common.json_line(summary)
    return 0


def cmd_bench_grounding(args: argparse.Namespace) -> int:
    from obeyed_core.eval.runtime import bench_grounding, print_grounding_table

    res = bench_grounding(cycles=args.cycles, seed=args.seed, size=common.parse_size(args.size),
                          crossview=args.crossview)
    print_grounding_table(res, common.stderr_console())
    common.json_line({k: res[k] for k in ("cycle_ms_median", "stages_ms", "vlm_calls_per_100_cycles")})
    return 0


def cmd_ground_episodes(args: argparse.Namespace) -> int:
    from obeyed_core.batch import ground_episodes

    r = ground_episodes(args.episodes, args.out, spec=common.grounder_spec(args), workers=args.workers,
                        ray_address=args.ray, progress=not args.no_progress)
    common.json_line({"episodes": r.episodes, "frames": r.frames, "seconds": r.seconds,
                      "frames_per_s": r.frames_per_s, "skipped": len(r.skipped), "failed": len(r.failed),
                      "backend": r.backend, "workers": r.workers})
    return 1 if r.failed else 0


def register(commands: Commands) -> None:
    p = commands.add("ground", cmd_ground, help="ground one scene folder written by `obeyed sim render`")
    p.add_argument("--scene", required=True)
    p.add_argument("--instruction", default=None, help="default: the scene's own instruction")
    p.add_argument("--out", required=True)
    common.add_grounder_args(p)

    p = commands.add("ground-episodes", cmd_ground_episodes,
                     help="ground every frame of recorded episodes (resumable, parallel)")
    p.add_argument("--episodes", required=True)
    p.add_argument("--out", required=True)
    common.add_grounder_args(p)
    p.add_argument("--ungated", action="store_true", help="call the VLM every frame")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: CPU count; 0 = this process)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="local | auto | HOST:PORT | ray://HOST:PORT (needs the ray extra)")
    p.add_argument("--no-progress", action="store_true")

    p = commands.add("grounding", cmd_eval_grounding, group="eval",
                     help="grounding quality over whole expert rollouts")
    common.add_scenario_args(p)
    common.add_grounder_args(p)
    p.add_argument("--episodes", type=common.positive_int, default=10)
    p.add_argument("--max-steps", type=common.positive_int, default=300)

    p = commands.add("grounding", cmd_bench_grounding, group="bench",
                     help="per-stage grounding cycle time; VLM calls gated vs ungated")
    p.add_argument("--cycles", type=common.positive_int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="720x540")
    common.add_crossview_arg(p)
