"""`obeyed sim render`, `obeyed sim demo`, `obeyed bench sim`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from obeyed_core.cli import common
from obeyed_core.cli.registry import Commands


def cmd_sim_render(args: argparse.Namespace) -> int:
    from obeyed_core.sim.scene_io import save_render

    scenario = common.scenario(args, args.seed)
    world = common.world(args)
    world.reset(scenario)
    out = save_render(world, scenario, Path(args.out))
    print(f"wrote {out}: {scenario.instruction!r} (target: {scenario.target})", file=sys.stderr)
    return 0


def cmd_sim_demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from obeyed_core.episode.runner import EpisodeRunner, build_policy, wilson_interval
    from obeyed_core.record.episodes import EpisodeRecording

    if args.record and Path(args.record).exists() and not Path(args.record).is_dir():
        raise common.CliError(f"--record {args.record}: is a file; name a folder to record episodes into")
    try:
        policy = build_policy(args.policy)
    except ValueError as e:
        raise common.CliError(str(e)) from e
    world = common.world(args)
    spec = common.grounder_spec(args)
    grounder = None
    if policy.needs_grounding or (args.record and not args.no_ground):
        # The expert reads ground truth; with --record a grounder watches so its files carry marks and views.
        grounder = spec.build()
    successes = 0
    bar = tqdm(range(args.episodes), desc=f"{args.policy} {args.scenario} k={args.k}", file=sys.stderr,
               unit="ep")
    try:
        for i in bar:
            scenario = common.scenario(args, args.seed + i)
            recording = None
            if args.record:
                recording = EpisodeRecording.for_scenario(Path(args.record), scenario, policy=args.policy, index=i,
                                                          vlm=args.vlm if grounder else "",
                                                          segmenter=args.segmenter if grounder else "",
                                                          source="obeyed sim demo",
                                                          max_steps=args.max_steps)
            runner = EpisodeRunner(world, scenario, policy, grounding=grounder, recording=recording,
                                   max_steps=args.max_steps)
            result = runner.run()
            successes += int(result.success)
            bar.set_postfix(success=f"{successes}/{i + 1}")
            tqdm.write(f"episode {i} seed {args.seed + i}: {'success' if result.success else 'failure'}"
                       f"{' (abstained)' if result.abstained else ''} steps={result.steps} target={result.target}"
                       f"{' - ' + result.reason if result.reason else ''}"
                       f"{' -> ' + str(recording.path) if recording else ''}", file=sys.stdout)
    finally:
        policy.close()
        if grounder is not None:
            grounder.close()
    lo, hi = wilson_interval(successes, args.episodes)
    common.json_line({"scenario": args.scenario, "k": args.k, "episodes": args.episodes, "successes": successes,
                      "success_rate": successes / max(args.episodes, 1), "ci95": [lo, hi]})
    return 0


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from obeyed_core.sim.bench import bench_sim, print_sim_table

    sizes = [common.parse_size(s) for s in args.sizes.split(",")]
    res = bench_sim(sizes=sizes, n=args.n, shader=args.shader)
    print_sim_table(res, common.stderr_console())
    common.json_line(res)
    return 0


def register(commands: Commands) -> None:
    p = commands.add("render", cmd_sim_render, group="sim",
                     help="render one scenario's base and wrist frames to a folder")
    common.add_scenario_args(p)
    p.add_argument("--out", required=True)

    p = commands.add("demo", cmd_sim_demo, group="sim",
                     help="run a policy (the scripted expert by default) over seeded episodes")
    common.add_scenario_args(p)
    p.add_argument("--episodes", type=common.positive_int, default=10)
    p.add_argument("--policy", default="expert", help="expert | grounded-geometric | openpi:HOST:PORT")
    common.add_grounder_args(p, depth=False)
    p.add_argument("--max-steps", type=common.positive_int, default=300)
    p.add_argument("--record", default=None, help="folder to record each episode into as MCAP")
    p.add_argument("--no-ground", action="store_true",
                   help="record the expert without grounding each step (no marks / grounded views)")

    p = commands.add("sim", cmd_bench_sim, group="bench", help="physics step and two-camera render time")
    p.add_argument("--sizes", default="720x540,360x270")
    p.add_argument("--n", type=int, default=30)
    p.add_argument("--shader", default="minimal", choices=["minimal", "default"])
