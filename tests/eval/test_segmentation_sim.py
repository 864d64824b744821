"""`obeyed eval segmentation` over a short expert rollout in the SAPIEN world: `sim` is the ground truth
(AP 1.0), `tabletop` gets a believable figure."""

from __future__ import annotations

import json

import pytest

from obeyed_core import cli

pytestmark = pytest.mark.sim

ARGS = ["--scenario", "distractors", "--k", "4", "--episodes", "1", "--seed", "5511", "--max-steps", "12",
        "--every-n", "6"]


def _run(sim_world, monkeypatch, capsys, segmenter: str) -> dict:  # noqa: ANN001
    monkeypatch.setattr(cli.common, "world", lambda args: sim_world)
    assert cli.main(["eval", "segmentation", "--segmenter", segmenter, *ARGS]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_sim_segmenter_is_the_ground_truth(sim_world, monkeypatch, capsys) -> None:  # noqa: ANN001
    res = _run(sim_world, monkeypatch, capsys, "sim")
    assert res["segmenter"] == "sim" and res["source"] == "sim rollouts"
    for view in ("base", "wrist"):
        s = res["views"][view]
        assert s["frames"] == 2
        for key in ("ap", "ap50", "ap75", "ap_robot_arm", "ap_object", "recall_objects_iou50"):
            assert s[key] == pytest.approx(1.0), (view, key)
        assert s["over_segmented"] == 0 and s["under_segmented"] == 0
    assert res["views"]["base"]["gt_objects"] >= 2 * 6  # target, 4 distractors and the bin, twice


def test_tabletop_gets_a_believable_figure(sim_world, monkeypatch, capsys) -> None:  # noqa: ANN001
    res = _run(sim_world, monkeypatch, capsys, "tabletop")
    base = res["views"]["base"]
    assert base["frames"] == 2 and base["ms_per_frame_median"] > 0
    # Objects standing apart on the table, seen with exact sim depth: tabletop finds them (at the first
    # steps its base-view masks can be as good as the ground truth).
    assert 0.0 < base["ap50"] <= 1.0 and 0.0 < base["ap"] <= base["ap50"]
    assert base["recall_objects_iou50"] > 0.5
    wrist = res["views"]["wrist"]
    assert wrist["frames"] == 2 and wrist["ap"] is not None and 0.0 <= wrist["ap"] <= 1.0
