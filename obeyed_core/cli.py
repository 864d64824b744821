"""`obeyed …`: the command line. Each subcommand imports what it needs, so `obeyed --help` stays fast.

Contracts other tools rely on (issue 2 §3, issue 3 §9): a command that reports a result prints one JSON
object as its last stdout line; progress bars and tables go to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _json_line(obj: dict[str, Any]) -> None:
    sys.stdout.flush()
    print(json.dumps(obj), flush=True)


def _stderr_console():  # noqa: ANN202 - rich is imported lazily
    from rich.console import Console

    return Console(stderr=True)


# --- doctor -------------------------------------------------------------------------------------------
def cmd_doctor(args: argparse.Namespace) -> int:
    from obeyed_core.doctor import print_report, run_checks

    return print_report(run_checks(with_sim=not args.no_sim))


# --- sim ----------------------------------------------------------------------------------------------
def _world(args: argparse.Namespace):  # noqa: ANN202
    from obeyed_core.sim.world import SimWorld, WorldConfig

    w, h = (int(x) for x in args.size.lower().split("x"))
    return SimWorld(WorldConfig(width=w, height=h, shader=args.shader))


def _scenario(args: argparse.Namespace, seed: int):  # noqa: ANN202
    from obeyed_core.sim.scenarios import sample_scenario

    return sample_scenario(args.scenario, k=args.k, background=args.background, seed=seed)


def cmd_sim_render(args: argparse.Namespace) -> int:
    from obeyed_core.sim.scene_io import save_render

    scenario = _scenario(args, args.seed)
    world = _world(args)
    world.reset(scenario)
    out = save_render(world, scenario, Path(args.out))
    print(f"wrote {out}: {scenario.instruction!r} (target: {scenario.target})", file=sys.stderr)
    return 0


def cmd_sim_demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from obeyed_core.record.episodes import EpisodeRecording
    from obeyed_core.sim.episode import run_episode, wilson_interval

    world = _world(args)
    policy = _make_sim_policy(args)
    grounder = None
    if args.record and args.policy == "expert" and not args.no_ground:
        # The expert reads ground truth; a grounder watches so its recordings carry marks and grounded views.
        from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder

        grounder = PerceptionGrounder(segmenter=args.segmenter, vlm=args.vlm, depth="sim",
                                      config=GrounderConfig(crossview="geometric"))
    successes = 0
    bar = tqdm(range(args.episodes), desc=f"{args.policy} {args.scenario} k={args.k}", file=sys.stderr,
               unit="ep")
    for i in bar:
        scenario = _scenario(args, args.seed + i)
        recording = None
        if args.record:
            recording = EpisodeRecording.for_scenario(Path(args.record), scenario, policy=args.policy, index=i,
                                                      world=world, runner=policy, grounder=grounder, vlm=args.vlm)
        try:
            result = run_episode(world, scenario, policy, max_steps=args.max_steps,
                                 on_step=recording.on_step if recording else None)
        except BaseException as e:
            if recording:
                recording.close({"success": False, "abstained": False, "reason": f"error: {e}"})
            raise
        if recording:
            recording.close(result)
        successes += int(result.success)
        bar.set_postfix(success=f"{successes}/{i + 1}")
        tqdm.write(f"episode {i} seed {args.seed + i}: {'success' if result.success else 'failure'}"
                   f"{' (abstained)' if result.abstained else ''} steps={result.steps} target={result.target}"
                   f"{' - ' + result.reason if result.reason else ''}"
                   f"{' -> ' + str(recording.path) if recording else ''}", file=sys.stdout)
    for closable in (policy, grounder):
        if hasattr(closable, "close"):
            closable.close()
    lo, hi = wilson_interval(successes, args.episodes)
    _json_line({"scenario": args.scenario, "k": args.k, "episodes": args.episodes, "successes": successes,
                "success_rate": successes / max(args.episodes, 1), "ci95": [lo, hi]})
    return 0


def _make_sim_policy(args: argparse.Namespace):  # noqa: ANN202
    from obeyed_core.policy.sim import make_sim_policy

    return make_sim_policy(args.policy, vlm=args.vlm, segmenter=args.segmenter)


# --- episodes -----------------------------------------------------------------------------------------
def cmd_episodes_list(args: argparse.Namespace) -> int:
    from rich.table import Table

    from obeyed_core.record.catalog import list_episodes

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
    _stderr_console().print(t)
    _json_line({"dir": args.dir, "episodes": len(eps), "ok": sum(e.status == "ok" for e in eps),
                "crashed": sum(e.status == "crashed" for e in eps)})
    return 0


def cmd_episodes_check(args: argparse.Namespace) -> int:
    from obeyed_core.record.catalog import check_episode

    report = check_episode(Path(args.file), recover=args.recover)
    print(report.text())
    return 0 if report.ok or report.recovered else 1


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from obeyed_core.sim.bench import bench_sim, print_sim_table

    sizes = [tuple(int(x) for x in s.lower().split("x")) for s in args.sizes.split(",")]
    res = bench_sim(sizes=sizes, n=args.n, shader=args.shader)
    print_sim_table(res, _stderr_console())
    _json_line(res)
    return 0


# --- grounding ----------------------------------------------------------------------------------------
def _grounder_config(args: argparse.Namespace):  # noqa: ANN202
    from obeyed_core.pipeline import GrounderConfig

    return GrounderConfig(mode=args.mode, crossview=args.crossview, language=args.language,
                          gated=not getattr(args, "ungated", False))


def _add_grounder_args(p: argparse.ArgumentParser, *, crossview: str = "vlm") -> None:
    p.add_argument("--vlm", default="oracle", help="oracle (sim oracle) | openai:URL[#model] | hf:PATH")
    p.add_argument("--segmenter", default="sim", help="sim | tabletop | yolo:PATH")
    p.add_argument("--depth", default="sim", help="sim | sensor | depth-anything:PATH")
    p.add_argument("--mode", default="full", choices=["full", "single-stage", "rgb-only", "single-stage-rgb", "none"])
    p.add_argument("--crossview", default=crossview, choices=["vlm", "geometric"])
    p.add_argument("--language", default="vlm", choices=["vlm", "rules"],
                   help="instruction parsing by the VLM or by the rule parser for the paper's templates")


def cmd_ground(args: argparse.Namespace) -> int:
    from obeyed_core.io import write_grounding
    from obeyed_core.pipeline import PerceptionGrounder
    from obeyed_core.sim.scene_io import load_render

    obs, scene = load_render(Path(args.scene))
    instruction = args.instruction or scene.get("instruction") or ""
    if not instruction:
        raise ValueError("no --instruction given and the scene folder has none")
    grounder = PerceptionGrounder(segmenter=args.segmenter, vlm=args.vlm, depth=args.depth,
                                  config=_grounder_config(args))
    try:
        obs.instruction = instruction
        g = grounder.start(instruction, obs)
        out = write_grounding(Path(args.out), obs, g, raw=grounder.raw)
    finally:
        grounder.close()
    print(f"wrote {out} ({g.vlm_label}): names={g.names} rejected={g.rejected} {g.reason}", file=sys.stderr)
    return 0


def cmd_eval_grounding(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from obeyed_core.eval.grounding import evaluate
    from obeyed_core.sim.scenarios import sample_scenario

    world = _world(args)
    scenarios = [sample_scenario(args.scenario, k=args.k, background=args.background, seed=args.seed + i)
                 for i in range(args.episodes)]
    bar = tqdm(total=len(scenarios), desc=f"eval grounding {args.scenario}", file=sys.stderr, unit="ep")

    def progress(ep) -> None:  # noqa: ANN001
        bar.update(1)
        med = float(sorted(ep.wrist_ious)[len(ep.wrist_ious) // 2]) if ep.wrist_ious else float("nan")
        tqdm.write(f"seed {ep.seed}: target={ep.target} base_correct={ep.base_correct} rejected={ep.rejected} "
                   f"wrist_iou_median={med:.3f} over {len(ep.wrist_ious)} frames vlm_calls={ep.vlm_calls}")

    report = evaluate(world, scenarios, segmenter=args.segmenter, vlm=args.vlm, depth=args.depth,
                      config=_grounder_config(args), max_steps=args.max_steps, progress=progress)
    bar.close()
    summary = report.summary()
    summary["vlm"] = "sim oracle" if args.vlm == "oracle" else args.vlm
    _json_line(summary)
    return 0


def cmd_bench_grounding(args: argparse.Namespace) -> int:
    from obeyed_core.eval.runtime import bench_grounding, print_grounding_table

    w, h = (int(x) for x in args.size.lower().split("x"))
    res = bench_grounding(cycles=args.cycles, seed=args.seed, size=(w, h), crossview=args.crossview)
    print_grounding_table(res, _stderr_console())
    _json_line({k: res[k] for k in ("cycle_ms_median", "stages_ms", "vlm_calls_per_100_cycles")})
    return 0


def cmd_bench_studio(args: argparse.Namespace) -> int:
    from app.bench import bench_studio, print_studio_table

    w, h = (int(x) for x in args.size.lower().split("x"))
    res = bench_studio(size=(w, h), windows=args.windows, seconds=args.seconds)
    print_studio_table(res, _stderr_console())
    _json_line({k: res[k] for k in ("base_hz", "wrist_hz", "studio_side_hz", "size")})
    return 0


def cmd_serve_grounding(args: argparse.Namespace) -> int:
    import uvicorn

    from app.grounding_service import create_service

    app = create_service(segmenter=args.segmenter, vlm=args.vlm, depth=args.depth,
                         config=_grounder_config(args))
    print(f"grounding service on http://{args.host}:{args.port} (docs at /docs, VLM {args.vlm})", file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level="info")
    return 0


# --- export / train -----------------------------------------------------------------------------------
def cmd_export_seg(args: argparse.Namespace) -> int:
    from obeyed_core.export.seg import export_seg

    rep = export_seg(args.episodes, args.out, fmt=args.format, val_fraction=args.val_fraction,
                     classes=args.classes, reviewed_only=args.reviewed_only, views=tuple(args.views),
                     every_n=args.every_n, seed=args.seed, overwrite=args.overwrite, coco_masks=args.coco_masks,
                     yolo_parts=args.yolo_parts)
    print(rep.text(), file=sys.stderr)
    _json_line(rep.to_json())
    return 0


def cmd_train_seg(args: argparse.Namespace) -> int:
    from obeyed_core.train import MissingExtraError, train_seg

    try:
        res = train_seg(args.data, model=args.model, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
                        optimizer=args.optimizer, device=args.device, project=args.project, name=args.name)
    except MissingExtraError as e:
        print(f"obeyed: error: {e}", file=sys.stderr)
        return 2
    _json_line({"save_dir": str(res.save_dir), "best": str(res.best) if res.best else None,
                "last": str(res.last) if res.last else None})
    return 0


def cmd_export_lerobot(args: argparse.Namespace) -> int:
    from obeyed_core.export.lerobot import export_lerobot

    rep = export_lerobot(args.episodes, args.out, views=args.views, fps=args.fps, repo_id=args.repo_id,
                         robot_type=args.robot_type, video_codec=args.video_codec, overwrite=args.overwrite,
                         progress=not args.no_progress)
    _json_line({"out": str(rep.out), "episodes": len(rep.episodes), "frames": rep.total_frames,
                "skipped": len(rep.skipped), "video_keys": list(rep.video_keys), "codec": rep.codec})
    return 0


def cmd_ground_episodes(args: argparse.Namespace) -> int:
    from obeyed_core.batch import ground_episodes

    r = ground_episodes(args.episodes, args.out, segmenter=args.segmenter, vlm=args.vlm, depth=args.depth,
                        config=_grounder_config(args), workers=args.workers, ray_address=args.ray,
                        progress=not args.no_progress)
    _json_line({"episodes": r.episodes, "frames": r.frames, "seconds": r.seconds, "frames_per_s": r.frames_per_s,
                "skipped": len(r.skipped), "failed": len(r.failed), "backend": r.backend, "workers": r.workers})
    return 1 if r.failed else 0


# --- studio -------------------------------------------------------------------------------------------
def cmd_studio(args: argparse.Namespace) -> int:
    from app.studio import run_studio

    w, h = (int(x) for x in args.size.lower().split("x"))
    run_studio(host=args.host, port=args.port, api_port=args.api_port, vlm=args.vlm, policy=args.policy,
               episodes_dir=Path(args.episodes), size=(w, h), block=True)
    return 0


# --- parser -------------------------------------------------------------------------------------------
def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True,
                   choices=["distractors", "absent", "spatial", "unseen", "background"])
    p.add_argument("--k", type=int, default=None, help="distractor count (distractors: 0, 1, 4, 7)")
    p.add_argument("--background", default=None,
                   help="background: tablecloth, backdrop, papers, tablecloth+backdrop")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="720x540", help="camera resolution WxH (default 720x540)")
    p.add_argument("--shader", default="minimal", choices=["minimal", "default"])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="obeyed", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("studio", help="the studio: live grounding, teleop, recording, rollouts, mask correction")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="the viser UI; the web API listens on port + 1")
    p.add_argument("--api-port", type=int, default=None)
    p.add_argument("--vlm", default="oracle", help="oracle (sim oracle) | openai:URL[#model] | hf:PATH")
    p.add_argument("--policy", default="expert", help="expert | grounded-geometric | openpi:HOST:PORT")
    p.add_argument("--episodes", default="episodes", help="where every episode is recorded (MCAP)")
    p.add_argument("--size", default="360x270",
                   help="sim camera resolution WxH (360x270 keeps the live view at 10 Hz on 2 CPU cores)")
    p.set_defaults(func=cmd_studio)

    p = sub.add_parser("doctor", help="check the Vulkan device, the sim, the browser and the optional extras")
    p.add_argument("--no-sim", action="store_true", help="skip building a sim world")
    p.set_defaults(func=cmd_doctor)

    sim = sub.add_parser("sim", help="the SAPIEN UR10e tabletop world").add_subparsers(dest="sim", required=True)
    p = sim.add_parser("render", help="render one scenario's base and wrist frames to a folder")
    _add_scenario_args(p)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_sim_render)
    p = sim.add_parser("demo", help="run a policy (the scripted expert by default) over seeded episodes")
    _add_scenario_args(p)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--policy", default="expert", help="expert | grounded-geometric")
    p.add_argument("--vlm", default="oracle")
    p.add_argument("--segmenter", default="sim")
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--record", default=None, help="folder to record each episode into as MCAP")
    p.add_argument("--no-ground", action="store_true",
                   help="record the expert without grounding each step (no marks / grounded views)")
    p.set_defaults(func=cmd_sim_demo)

    bench = sub.add_parser("bench", help="benchmarks that print a table of medians").add_subparsers(
        dest="bench", required=True)
    p = bench.add_parser("sim", help="physics step and two-camera render time")
    p.add_argument("--sizes", default="720x540,360x270")
    p.add_argument("--n", type=int, default=30)
    p.add_argument("--shader", default="minimal", choices=["minimal", "default"])
    p.set_defaults(func=cmd_bench_sim)

    eps = sub.add_parser("episodes", help="recorded MCAP episodes").add_subparsers(dest="episodes", required=True)
    p = eps.add_parser("list", help="the catalog of a folder of episodes")
    p.add_argument("dir", nargs="?", default="episodes")
    p.set_defaults(func=cmd_episodes_list)
    p = eps.add_parser("check", help="validate an episode file; --recover rebuilds what a crash left")
    p.add_argument("file")
    p.add_argument("--recover", action="store_true", help="write a valid .mcap from a crashed .mcap.part")
    p.set_defaults(func=cmd_episodes_check)

    export = sub.add_parser("export", help="training data from recorded episodes").add_subparsers(
        dest="export", required=True)
    p = export.add_parser("seg", help="segmentation training data (YOLO-seg / COCO), corrections applied")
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
    p.set_defaults(func=cmd_export_seg)

    p = export.add_parser("lerobot", help="LeRobot dataset format v2.1 (what openpi fine-tunes on)")
    p.add_argument("--episodes", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--views", default="grounded", choices=["grounded", "raw", "both"])
    p.add_argument("--fps", type=int, default=10)
    p.add_argument("--repo-id", default="local/obeyed")
    p.add_argument("--robot-type", default="ur10e")
    p.add_argument("--video-codec", default="auto", help="auto (AV1 via libsvtav1, else H.264) | av1 | h264 | hevc")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_export_lerobot)

    p = sub.add_parser("ground-episodes", help="ground every frame of recorded episodes (resumable, parallel)")
    p.add_argument("--episodes", required=True)
    p.add_argument("--out", required=True)
    _add_grounder_args(p, crossview="geometric")
    p.add_argument("--ungated", action="store_true", help="call the VLM every frame")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: CPU count; 0 = this process)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="local | auto | HOST:PORT | ray://HOST:PORT (needs the ray extra)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_ground_episodes)

    train = sub.add_parser("train", help="fine-tuning").add_subparsers(dest="train", required=True)
    p = train.add_parser("seg", help="fine-tune YOLO11-seg on an export (optional `yolo` extra, AGPL-3.0)")
    p.add_argument("--data", required=True, type=Path, help="an export folder or its data.yaml")
    p.add_argument("--model", default="yolo11n-seg.yaml", help="a .yaml (random init) or a local .pt")
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--imgsz", type=int, default=960)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--optimizer", default="AdamW")
    p.add_argument("--device", default="cpu")
    p.add_argument("--project", type=Path, default=Path("runs/seg"))
    p.add_argument("--name", default="train")
    p.set_defaults(func=cmd_train_seg)

    p = sub.add_parser("ground", help="ground one scene folder written by `obeyed sim render`")
    p.add_argument("--scene", required=True)
    p.add_argument("--instruction", default=None, help="default: the scene's own instruction")
    p.add_argument("--out", required=True)
    _add_grounder_args(p)
    p.set_defaults(func=cmd_ground)

    ev = sub.add_parser("eval", help="evaluations against the sim's ground truth").add_subparsers(
        dest="eval", required=True)
    p = ev.add_parser("grounding", help="grounding quality over whole expert rollouts")
    _add_scenario_args(p)
    _add_grounder_args(p)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--max-steps", type=int, default=300)
    p.set_defaults(func=cmd_eval_grounding)

    p = bench.add_parser("grounding", help="per-stage grounding cycle time; VLM calls gated vs ungated")
    p.add_argument("--cycles", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="720x540")
    p.add_argument("--crossview", default="geometric", choices=["vlm", "geometric"])
    p.set_defaults(func=cmd_bench_grounding)

    p = bench.add_parser("studio", help="live stream update rate per view in a real headless Chromium")
    p.add_argument("--size", default="360x270")
    p.add_argument("--windows", type=int, default=3)
    p.add_argument("--seconds", type=float, default=5.0)
    p.set_defaults(func=cmd_bench_studio)

    serve = sub.add_parser("serve", help="HTTP services").add_subparsers(dest="serve", required=True)
    p = serve.add_parser("grounding", help="the grounding module as an HTTP service (OpenAPI at /docs)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8090)
    _add_grounder_args(p)
    p.set_defaults(func=cmd_serve_grounding, segmenter="tabletop", depth="sensor")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"obeyed: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
