"""The grounded-geometric baseline: picks from the grounded views alone, abstains on rejection."""

from __future__ import annotations

import numpy as np
import pytest

from obeyed_core.episode.runner import EpisodeRunner
from obeyed_core.geometry.colorize import colorize_depth
from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder
from obeyed_core.policy.base import EpisodeContext
from obeyed_core.policy.geometric import (
    GroundedGeometricPolicy,
    PerceivedPlanner,
    PerceivedWorld,
    TargetEstimate,
    decode_depth,
    estimate_target,
    pick_estimate,
    touches_border,
)
from obeyed_core.sim.scenarios import sample_scenario


def test_decode_depth_inverts_the_colormap_within_one_step() -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.2, 1.9, (40, 50)).astype(np.float32)
    depth[:5] = 0.0
    mask = np.ones(depth.shape, bool)
    decoded = decode_depth(colorize_depth(depth), mask)
    assert np.all(decoded[:5] == 0)
    assert np.abs(decoded[5:] - depth[5:]).max() <= 2.0 / 255 + 1e-6


def test_estimate_target_finds_centre_top_and_narrow_axis() -> None:
    rng = np.random.default_rng(1)
    # A 10 x 4 cm box, 12 cm tall, long side along world y: the fingers must close along x.
    pts = np.column_stack([rng.uniform(-0.02, 0.02, 4000) + 0.6, rng.uniform(-0.05, 0.05, 4000) - 0.1,
                           rng.uniform(0.0, 0.12, 4000)])
    est = estimate_target(pts, "test")
    assert est is not None
    assert abs(est.x - 0.6) < 0.005 and abs(est.y + 0.1) < 0.005 and abs(est.top - 0.12) < 0.005
    assert abs(abs(np.cos(est.yaw)) - 1.0) < 0.02  # closing axis along x
    assert estimate_target(pts[:10], "test") is None  # too few points to trust


def test_a_tin_seen_end_on_is_grasped_across_its_narrow_side() -> None:
    # A 10 x 6 cm tin, 8.5 cm tall, long side along world x, as the base camera sees it from the +x end:
    # the whole lid from above and the end wall facing the camera, nothing of the long walls. The wall is
    # all there is at grasp height, and it runs along y: reading the axis there closed the fingers across
    # the 10 cm length, wider than the gripper opens (distractors k=7 seed 20019).
    rng = np.random.default_rng(3)
    lid = np.column_stack([rng.uniform(-0.05, 0.05, 600), rng.uniform(-0.03, 0.03, 600), np.full(600, 0.085)])
    end = np.column_stack([np.full(900, 0.05), rng.uniform(-0.03, 0.03, 900), rng.uniform(0.0, 0.085, 900)])
    est = estimate_target(np.concatenate([lid, end]) + [0.6, -0.1, 0.0], "base")
    assert est is not None
    assert abs(abs(np.sin(est.yaw)) - 1.0) < 0.02, np.degrees(est.yaw)  # closing along y, the 6 cm side


def _bottle(rng: np.random.Generator, n: int, top: float) -> np.ndarray:
    """Surface points of a 6.5 cm round bottle at (0.68, 0.19) from the table up to `top`."""
    a = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([0.68 + 0.0325 * np.cos(a), 0.19 + 0.0325 * np.sin(a), rng.uniform(0.0, top, n)])


def test_a_target_cut_off_by_the_wrist_image_border_is_estimated_from_the_base_view() -> None:
    rng = np.random.default_rng(2)
    base = _bottle(rng, 600, 0.28)  # the whole 28 cm bottle, seen from the base camera
    lower = _bottle(rng, 1600, 0.107)  # its lower part: the rest is beyond the wrist image's border
    est = pick_estimate(lower, True, base)
    assert est is not None and est.source == "base" and abs(est.top - 0.28) < 0.01
    whole = pick_estimate(_bottle(rng, 1600, 0.28), False, base)
    assert whole is not None and whole.source == "wrist"  # in view entirely: the wrist's closer look wins
    fallback = pick_estimate(lower, True, base[:10])
    assert fallback is not None and fallback.source == "wrist-clipped"  # ranked below a base estimate


def test_touches_border_sees_masks_at_any_edge_only() -> None:
    m = np.zeros((20, 30), bool)
    m[5:10, 5:10] = True
    assert not touches_border(m)
    for edge in (np.s_[0, 3], np.s_[19, 3], np.s_[3, 0], np.s_[3, 29]):
        e = m.copy()
        e[edge] = True
        assert touches_border(e)


@pytest.mark.sim
def test_first_estimate_of_a_tall_bottle_cut_off_in_the_wrist_view_has_its_real_top(sim_world) -> None:  # noqa: ANN001
    # distractors k=7 seed 10: the wrist camera at home sees only the green oil bottle's lower 11 cm (its
    # 28 cm top is beyond the image's left edge); taking that for the object put the grasp 17 cm too low.
    scenario = sample_scenario("distractors", k=7, seed=10)
    grounder = PerceptionGrounder(segmenter="sim", vlm="oracle", depth="sim",
                                  config=GrounderConfig(crossview="geometric"))
    try:
        sim_world.reset(scenario)
        obs = sim_world.observe(scenario.instruction)
        policy = GroundedGeometricPolicy()
        policy.reset(EpisodeContext(scenario.instruction, 10.0, {}, None))
        policy.act(grounder.begin(scenario.instruction).step(obs), obs)
    finally:
        grounder.close()
    T = sim_world.object_pose(scenario.target)
    top = float(T[2, 3]) + sim_world.object_spec(scenario.target).height
    assert abs(policy.info["top"] - top) < 0.01, policy.info
    assert np.hypot(*(np.array(policy.info["target_xy"]) - T[:2, 3])) < 0.02, policy.info


def _run(world, scenario, max_steps: int):  # noqa: ANN001, ANN202
    grounder = PerceptionGrounder(segmenter="sim", vlm="oracle", depth="sim",
                                  config=GrounderConfig(crossview="geometric"))
    try:
        return EpisodeRunner(world, scenario, GroundedGeometricPolicy(), grounding=grounder,
                             max_steps=max_steps).run()
    finally:
        grounder.close()


@pytest.mark.sim
def test_grounded_geometric_picks_the_target(sim_world) -> None:  # noqa: ANN001
    result = _run(sim_world, sample_scenario("distractors", k=1, seed=4), max_steps=250)
    assert result.success, result.reason
    assert not result.abstained


@pytest.mark.sim
def test_grounded_geometric_abstains_when_grounding_rejects(sim_world) -> None:  # noqa: ANN001
    result = _run(sim_world, sample_scenario("absent", seed=2), max_steps=50)
    assert result.abstained and result.success
    assert result.steps == 1
    assert "not in the base view" in result.reason


def _perceived(heights: dict, rest: dict) -> PerceivedWorld:
    est = TargetEstimate(0.6, -0.1, 0.12, 0.0, 0.05, "base")
    return PerceivedWorld("bottle", (0.0, 0.8), est, np.zeros(6), heights=heights, rest_heights=rest)


def test_the_rise_of_the_target_is_read_from_whichever_view_saw_it_before_and_sees_it_now() -> None:
    # distractors k=4 seed 7004 with a trained YOLO: the base view lost the mayonnaise bottle under the
    # gripper from the descent on; the bottle came up 28 cm in the gripper, seen all along in the wrist
    # view, but the "did it come up" check read only the base view, released it and failed twice.
    assert _perceived({"wrist": 0.43}, {"base": 0.07, "wrist": 0.13}).rise() == pytest.approx(0.30)
    assert _perceived({"base": 0.09, "wrist": 0.43}, {"base": 0.07, "wrist": 0.13}).rise() == pytest.approx(0.02)
    assert _perceived({"base": 0.30}, {"wrist": 0.13}).rise() is None  # not seen in the same view before
    assert _perceived({}, {"base": 0.07}).rise() is None


def test_a_target_lost_from_both_views_after_the_lift_counts_as_held() -> None:
    # distractors k=4 seed 7003 with a trained YOLO: the spice bottle between the fingers was proposed in
    # neither view from the descent on; it came up 33 cm in the gripper, and the policy, reading "did not
    # come up" from no points at all, opened the gripper and failed twice. A grasp that fails leaves the
    # target where it stood, in view once the gripper rises; one that holds it takes it out of sight.
    def holding(heights: dict) -> bool:
        planner = PerceivedPlanner(control_hz=10.0)
        world = _perceived(heights, {"base": 0.07, "wrist": 0.13})
        world.gripper_closed = True
        planner._world, planner._target, planner._start_z = world, world.target, 0.0
        return planner._holding()

    assert holding({})  # out of sight in both views
    assert holding({"wrist": 0.43})  # seen to rise 30 cm
    assert not holding({"base": 0.075})  # seen where it stood
