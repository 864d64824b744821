"""Grounding graded fairly for any segmenter: the sim oracle names marks from the frame's ground truth, and
the metrics judge a selection by its mask overlap with the target's ground truth, never by label."""

from __future__ import annotations

import json

import pytest

from obeyed_core import cli
from obeyed_core.eval.grounding import evaluate
from obeyed_core.pipeline import GrounderConfig, GrounderSpec
from obeyed_core.sim.scenarios import sample_scenario

pytestmark = pytest.mark.sim

SEED = 5511  # the scene where every tabletop episode was rejected ("sim oracle selected no mark")


@pytest.mark.parametrize("crossview", ["geometric", "vlm"])
def test_tabletop_proposals_ground_the_target(sim_world, crossview: str) -> None:  # noqa: ANN001
    sc = sample_scenario("distractors", k=4, seed=SEED)
    report = evaluate(sim_world, [sc], spec=GrounderSpec(segmenter="tabletop",
                                                         config=GrounderConfig(crossview=crossview)), max_steps=8)
    ep = report.episodes[0]
    assert not ep.rejected, "the sim oracle rejected tabletop proposals"
    assert ep.base_correct and ep.base_iou >= 0.5
    s = report.summary()
    assert s["base_target_accuracy"] == 1.0 and s["segmenter"] == "tabletop"


def test_sim_segmenter_still_grounds_exactly(sim_world) -> None:  # noqa: ANN001
    sc = sample_scenario("distractors", k=4, seed=SEED)
    report = evaluate(sim_world, [sc], spec=GrounderSpec(config=GrounderConfig(crossview="vlm")), max_steps=8)
    ep = report.episodes[0]
    assert ep.base_correct and ep.base_iou == pytest.approx(1.0, abs=1e-6)
    # Every wrist frame exact. Before the tracker and gate fixes, frames 2 and 4 were 0.0 here (the gated VLM
    # cross-view lost the target for a cycle while a new object's track was being confirmed).
    assert ep.wrist_ious == pytest.approx([1.0] * 8, abs=1e-6)


def test_eval_grounding_command_with_tabletop(sim_world, monkeypatch, capsys) -> None:  # noqa: ANN001
    monkeypatch.setattr(cli.common, "world", lambda args: sim_world)
    assert cli.main(["eval", "grounding", "--scenario", "distractors", "--k", "4", "--episodes", "1",
                     "--seed", str(SEED), "--segmenter", "tabletop", "--crossview", "geometric",
                     "--max-steps", "8"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["base_target_accuracy"] == 1.0
    assert res["segmenter"] == "tabletop" and res["vlm"] == "sim oracle"
