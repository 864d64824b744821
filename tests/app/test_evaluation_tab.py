"""The studio's Evaluation tab wired to the rollout browser: a failed episode opens at its failure frame."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
import viser
from synthetic_episode import write_episode

from app.evaluation import EvaluationTab, default_eval_dir, open_in_rollouts
from app.rollouts import RolloutBrowser
from obeyed_core.eval import paper, report
from obeyed_core.eval.protocols import Cell, ScenarioSpec


def _results(folder: Path, cell: Cell, frame: int) -> None:
    """results.json with one successful and one failed episode of `cell` (the failure at `frame`)."""
    rt = {"stages_ms": {"segment": 2.0}, "cycle_ms_median": 10.0, "grounding_ms_median": 6.0,
          "policy_ms_median": 4.0, "vlm_calls": 2, "vlm_ms_total": 1.0, "vlm_ms_per_call": 0.5,
          "vlm_label": "sim oracle", "rollout_s": 3.0, "cycles": 30}
    eps = []
    for i, ok in enumerate((True, False)):
        sc = cell.scenario.scenario(i, 0)
        eps.append({"cell": cell.to_dict(), "cell_id": cell.slug, "episode": i, "seed": sc.seed,
                    "scenario": sc.to_dict(), "success": ok, "abstained": False,
                    "reason": "ok" if ok else "the target is not in the bin",
                    "recording": f"recordings/{cell.slug}/{i:03d}.mcap", "failure_frame": None if ok else frame,
                    "runtime": rt})
    doc = {"schema": paper.SCHEMA, "created": "2026-01-01T00:00:00", "episodes": eps, "vlm_label": "sim oracle",
           "planned_episodes": 2, "versions": {}, "machine": {"cpu_count": 2, "platform": "p"},
           "config": {"policies": [cell.policy], "segmenters": ["sim"], "size": "360x270", "episodes": 2,
                      "base_seed": 0, "max_steps": 300}}
    (folder / "results.json").write_text(json.dumps(doc))


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    srv = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    yield srv
    srv.stop()


def test_default_reports_folder_is_evaluations_beside_the_episodes(tmp_path: Path) -> None:
    assert default_eval_dir(tmp_path / "episodes") == (tmp_path / "evaluations").resolve()


def test_failed_episode_opens_in_the_rollout_browser_at_its_failure_frame(tmp_path: Path,
                                                                         server: viser.ViserServer) -> None:
    cell = Cell("policy", ScenarioSpec("distractors", k=4), "grounded-geometric", "sim", "full", "oracle")
    run = tmp_path / "evaluations" / "grid-a"
    rec = run / "recordings" / cell.slug
    rec.mkdir(parents=True)
    write_episode(rec / "001.mcap", 8)
    _results(run, cell, frame=5)
    report.render_report(run)
    tabs = server.gui.add_tab_group()
    rollouts = RolloutBrowser(server, tmp_path / "episodes", tabs)
    try:
        tab = EvaluationTab(server, tmp_path / "evaluations", tabs,
                            open_episode=lambda p, f: open_in_rollouts(rollouts, p, f))
        assert tab.refresh() == ["grid-a"]
        tab.report_dd.value = "grid-a"  # as the operator picks it: the dropdown's callback shows the report
        assert tab.report is not None and "| grounded-geometric / sim |" in tab.tables_md.content
        assert tab.failure_dd.value.endswith("#1 (seed 1)")
        assert tab.open_selected() == (rec / "001.mcap", 5)
        assert rollouts.current is not None and rollouts.current.path == rec / "001.mcap"
        assert int(rollouts.slider.value) == 5 and rollouts.time_md.content.startswith("**Frame** 5 / 7")
        assert "Opened in the Rollouts tab at frame 5" in tab.failure_md.content
        (rec / "001.mcap").unlink()  # a recording deleted since: the tab says so, the studio stays up
        tab.open_selected()
        assert tab.failure_md.content.startswith("**Cannot open**")
    finally:
        rollouts.stop()


def test_a_new_episode_in_the_catalog_does_not_take_over_the_views(server: viser.ViserServer,
                                                                  tmp_path: Path) -> None:
    """An episode ending refreshes the picker; that must not open it (and put the live views into replay)."""
    eps = tmp_path / "episodes"
    eps.mkdir()
    rollouts = RolloutBrowser(server, eps, server.gui.add_tab_group())
    try:
        write_episode(eps / "first.mcap", 4)
        rollouts.refresh()
        assert rollouts.current is None, "refreshing the catalog opened an episode"
        rollouts.episode_dd.value = "first.mcap"  # the operator picks it
        assert rollouts.current is not None and rollouts.current.path.name == "first.mcap"
    finally:
        rollouts.stop()
