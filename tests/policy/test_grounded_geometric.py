"""The grounded-geometric baseline: picks from the grounded views alone, abstains on rejection."""

from __future__ import annotations

import numpy as np
import pytest

from obeyed_core.episode.runner import EpisodeRunner
from obeyed_core.geometry.colorize import colorize_depth
from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder
from obeyed_core.policy.geometric import GroundedGeometricPolicy, decode_depth, estimate_target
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
