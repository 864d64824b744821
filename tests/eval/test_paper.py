"""`obeyed eval paper` / `eval report`: seed scheme, the grid, resumability, results.json, report rendering."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from obeyed_core import cli
from obeyed_core.eval import paper, protocols, report
from obeyed_core.eval.protocols import Cell, ScenarioSpec, build_cells, config_hash
from obeyed_core.sim.objects import SEEN_NAMES
from obeyed_core.sim.scenarios import sample_scenario


# --- seed scheme -------------------------------------------------------------------------------------------
def test_unfiltered_cells_use_base_seed_plus_episode_like_sim_demo() -> None:
    spec = ScenarioSpec("distractors", k=4)
    assert [spec.seed(i, 10) for i in range(3)] == [10, 11, 12]
    sc = spec.scenario(2, 10)
    assert sc.seed == 12 and sc.to_dict() == sample_scenario("distractors", k=4, seed=12).to_dict()
    assert ScenarioSpec("background", background="papers").scenario(0, 3).background == "papers"


def test_absent_per_object_seeds_name_that_object_in_increasing_order() -> None:
    for name in SEEN_NAMES[:3]:
        spec = ScenarioSpec("absent", absent_object=name)
        seeds = [spec.seed(i, 5) for i in range(3)]
        assert seeds == sorted(seeds) and len(set(seeds)) == 3 and seeds[0] >= 5
        for i, s in enumerate(seeds):
            sc = spec.scenario(i, 5)
            assert sc.seed == s and sc.queried == name and sc.target is None
            assert name not in sc.names  # the named object is absent
        # no seed between base and the first match names the object
        assert all(sample_scenario("absent", seed=s).queried != name for s in range(5, seeds[0]))


def test_spatial_per_word_seeds_ask_for_that_word() -> None:
    for word in ("left", "right"):
        spec = ScenarioSpec("spatial", spatial=word)
        assert [spec.scenario(i, 0).spatial for i in range(2)] == [word, word]
    with pytest.raises(ValueError, match=">= 0"):
        ScenarioSpec("spatial", spatial="left").seed(-1, 0)


def test_grid_shares_seeds_across_policies_and_dedupes_the_full_ablation_row() -> None:
    cells = build_cells(policies=["expert", "grounded-geometric"], segmenters=["sim"], vlm="oracle",
                        groups=protocols.GROUPS)
    assert len(cells) == len(set(cells))
    keys = [c.slug for c in cells]
    assert len(keys) == len(set(keys))
    ablation = [c for c in cells if c.kind == "policy" and c.mode != "full"]
    assert {c.policy for c in ablation} == {"grounded-geometric"}  # the expert ignores grounding
    assert {c.mode for c in ablation} == {"single-stage", "rgb-only", "single-stage-rgb", "none"}
    # the full-mode 4-distractor cell of the main table is also the ablation's full row (one cell, not two)
    k4 = [c for c in cells if c.policy == "grounded-geometric" and c.mode == "full" and c.scenario.key == "distractors-k4"]
    assert len(k4) == 1
    grounding = [c for c in cells if c.kind == "grounding"]
    assert len(grounding) == 5 * 3 and {c.policy for c in grounding} == {"expert"}
    n_main = 4 + len(SEEN_NAMES) + 3 + 1 + 4
    assert sum(c.kind == "policy" and c.mode == "full" and c.policy == "expert" for c in cells) == n_main
    with pytest.raises(ValueError, match="choose from"):
        protocols.parse_groups("distractors,bogus")


def test_config_hash_changes_with_what_decides_the_outcome() -> None:
    c = Cell("policy", ScenarioSpec("distractors", k=1), "expert", "sim", "full", "oracle")
    base = {"size": "360x270", "max_steps": 300}
    h = config_hash(c, episode=0, seed=0, settings=base)
    assert h == config_hash(c, episode=0, seed=0, settings=dict(base))
    assert h != config_hash(c, episode=0, seed=0, settings={**base, "size": "720x540"})
    assert h != config_hash(c, episode=1, seed=0, settings=base)
    assert h != config_hash(Cell("policy", c.scenario, "expert", "tabletop", "full", "oracle"), episode=0, seed=0,
                            settings=base)


# --- failure frame, report tables (no sim) ---------------------------------------------------------------
def test_failure_frame_prefers_wrong_grounding_then_abstention_then_last_phase() -> None:
    w = paper._Watch()
    for step, ph in [(0, "approach"), (1, "approach"), (4, "descend"), (9, "close"), (15, "lift")]:
        w.phase(step, ph)
    assert w.phases == [(0, "approach"), (4, "descend"), (9, "close"), (15, "lift")]
    assert w.failure_frame(True, False, 20) is None
    assert w.failure_frame(False, False, 20) == 15
    assert w.failure_frame(False, True, 20) == 0
    w.wrong_frame = 3
    assert w.failure_frame(False, False, 20) == 3


def _episode(cell: Cell, i: int, success: bool, **extra) -> dict:
    sc = cell.scenario.scenario(i, 0)
    rt = {"stages_ms": {"segment": 2.0, "depth_wait": 1.0, "colorize_mask": 1.0, "crossview": 0.5},
          "cycle_ms_median": 10.0, "grounding_ms_median": 6.0, "policy_ms_median": 4.0, "vlm_calls": 2,
          "vlm_ms_total": 1.0, "vlm_ms_per_call": 0.5, "vlm_label": "sim oracle", "rollout_s": 3.0, "cycles": 30}
    return {"cell": cell.to_dict(), "cell_id": cell.slug, "episode": i, "seed": sc.seed, "scenario": sc.to_dict(),
            "success": success, "abstained": False, "reason": "ok" if success else "food can is not in the bin",
            "recording": f"recordings/{cell.slug}/{i:03d}.mcap", "failure_frame": None if success else 7,
            "runtime": rt, **extra}


def _synthetic_doc() -> dict:
    g = "grounded-geometric"
    k7 = Cell("policy", ScenarioSpec("distractors", k=7), g, "sim", "full", "oracle")
    ab = Cell("policy", ScenarioSpec("absent", absent_object=SEEN_NAMES[0]), g, "sim", "full", "oracle")
    ex = Cell("policy", ScenarioSpec("distractors", k=7), "expert", "sim", "full", "oracle")
    eps = [_episode(k7, i, i != 2) for i in range(4)] + [_episode(ab, i, True) for i in range(2)]
    eps.append({**_episode(ex, 1, True), "runtime": {**_episode(ex, 1, True)["runtime"], "rollout_s": 2.0}})
    return {"schema": paper.SCHEMA, "created": "now", "episodes": eps, "vlm_label": "sim oracle",
            "planned_episodes": 7, "versions": {"numpy": "x"}, "machine": {"cpu_count": 2, "platform": "p"},
            "config": {"policies": [g], "segmenters": ["sim"], "size": "360x270", "episodes": 4, "base_seed": 0,
                       "max_steps": 300}}


def test_tables_count_successes_with_wilson_intervals_and_list_failures() -> None:
    from obeyed_core.episode.runner import wilson_interval

    t = report.build_tables(_synthetic_doc())
    k7 = t["distractors"][0]["k"][7]
    assert (k7["n"], k7["successes"]) == (4, 3) and k7["ci95"] == list(wilson_interval(3, 4))
    assert t["distractors"][0]["k"][0]["n"] == 0
    assert t["absent"][0]["all"]["rate"] == 1.0
    (fail,) = t["failures"]
    assert fail["episode"] == 2 and fail["frame"] == 7 and fail["recording"].endswith("002.mcap")
    assert fail["url"] == f"{report.STUDIO_URL}/replay?episode={fail['recording']}&frame=7"
    rt = t["runtime"][0]
    assert rt["policy"] == "grounded-geometric" and rt["stages_ms"]["geometric"] == 2.0 and rt["vlm_ms_per_call"] == 0.5
    assert (rt["expert_rollout_s"], rt["expert_episodes"], rt["rollout_s"]) == (2.0, 1, 3.0)  # paired by scene
    hm = t["heatmap"]["grounded-geometric / sim"][SEEN_NAMES[0]]
    assert sum(n for _, n in hm.values()) == 2 and sum(p for p, _ in hm.values()) == 0


def test_paper_figures_are_the_papers() -> None:
    P = report.PAPER
    assert P["distractors"]["pct"] == {0: 93.8, 1: 92.7, 4: 85.0, 7: 79.2}
    assert P["ablation"]["pct"]["none"] == (5, 20, 11) and P["ablation"]["pct"]["single-stage-rgb"] == (71, 37, 57)
    assert P["runtime"]["s"]["cycle_parallel"] == 0.62 and P["rollout"]["s"] == {"grounded": 29.83, "raw_policy": 26.45}


def _valid_png(path: Path) -> None:
    img = cv2.imread(str(path))
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 100, path


def test_report_renders_from_results_json_alone(tmp_path: Path) -> None:
    (tmp_path / "results.json").write_text(json.dumps(_synthetic_doc()))
    paths = report.render_report(tmp_path)
    for name in ("distractors", "absent_heatmap", "ablation", "runtime"):
        _valid_png(paths[name])
    md, page = paths["markdown"].read_text(), paths["html"].read_text()
    assert "| grounded-geometric / sim |" in md and "75.0 % [30, 95] (3/4)" in md
    assert "<img src='plots/distractors.png'" in page and "frame 7" in page
    assert "93.8 %" in md and "sim oracle" in md
    reports = report.list_reports(tmp_path)
    assert [r["episodes"] for r in reports] == [7] and reports[0]["html"]
    loaded = report.load_report(tmp_path)
    assert loaded["failures"][0]["recording_path"] == tmp_path / loaded["failures"][0]["recording"]


def test_report_of_a_folder_without_results_is_one_error_line(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert cli.main(["eval", "report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run `obeyed eval paper" in err[0]
    (tmp_path / "results.json").write_text("{}")
    assert cli.main(["eval", "report", str(tmp_path)]) == 2


def test_bad_policy_is_one_error_line(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert cli.main(["eval", "paper", "--out", str(tmp_path), "--policy", "bogus"]) == 2
    assert "expected expert, grounded-geometric or openpi" in capsys.readouterr().err


# --- a tiny real run: resumable, recorded, results.json, report -------------------------------------------
@pytest.mark.sim
def test_results_record_the_commit_the_run_started_on_not_the_one_checked_out_later(monkeypatch) -> None:  # noqa: ANN001
    """A run takes hours and results.json is rewritten throughout it: a `git checkout` meanwhile must not make
    it claim a commit whose code never ran (seen: a run started on one commit reported the next one)."""
    import subprocess

    heads = iter(["aaaaaaa", "bbbbbbb", "ccccccc"])

    def fake_run(cmd, **kw):  # noqa: ANN001, ANN003, ANN202
        if cmd[:2] == ["git", "rev-parse"]:
            return subprocess.CompletedProcess(cmd, 0, stdout=next(heads) + "\n", stderr="")
        raise AssertionError(cmd)

    paper.versions.cache_clear()
    monkeypatch.setattr(paper.subprocess, "run", fake_run)
    try:
        assert paper.versions()["git"] == "aaaaaaa"
        assert paper.versions()["git"] == "aaaaaaa"  # HEAD moved to bbbbbbb: the loaded code did not
    finally:
        paper.versions.cache_clear()


def test_tiny_run_resumes_records_and_reports(sim_world, tmp_path: Path) -> None:  # noqa: ANN001
    from obeyed_core.record.catalog import summarize_episode

    cfg = paper.PaperConfig(out=tmp_path, episodes=2, policies=("expert", "grounded-geometric"),
                            groups=("unseen", "runtime"), size=(720, 540), max_steps=2, limit=2)
    ran: list[tuple[str, int]] = []
    first = paper.run_paper(cfg, world=sim_world, progress=False, on_result=lambda r: ran.append((r["cell_id"], r["episode"])))
    assert (first.ran, first.skipped, first.remaining, first.failed) == (2, 0, 4, [])
    # "killed" after 2 episodes; the whole grid now runs only the 4 left
    whole = paper.PaperConfig(**{**cfg.__dict__, "limit": None})
    second = paper.run_paper(whole, world=sim_world, progress=False, on_result=lambda r: ran.append((r["cell_id"], r["episode"])))
    assert (second.ran, second.skipped, second.remaining) == (4, 2, 0)
    assert len(ran) == len(set(ran)) == 6  # 3 cells x 2 episodes, none run twice
    # a result from another configuration is not reused
    one = next((tmp_path / "episodes").rglob("000.json"))
    stale = json.loads(one.read_text())
    one.write_text(json.dumps({**stale, "config_hash": "0" * 16}))
    assert paper.run_paper(whole, world=sim_world, progress=False).ran == 1

    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["schema"] == paper.SCHEMA and doc["planned_episodes"] == 6 and len(doc["episodes"]) == 6
    assert doc["machine"]["cpu_count"] >= 1 and "numpy" in doc["versions"] and "platform" in doc["machine"]
    assert all(e["versions"] == paper.versions() for e in doc["episodes"])  # each episode: the code that ran it
    assert "base_seed + i" in doc["seed_scheme"] and doc["vlm_label"] == "sim oracle"
    for e in doc["episodes"]:
        assert {"seed", "success", "abstained", "reason", "steps", "config_hash", "recording", "runtime",
                "failure_frame", "scenario"} <= set(e)
        assert e["seed"] == e["episode"] and e["steps"] <= 2
        s = summarize_episode(tmp_path / e["recording"])
        assert s.status == "ok" and s.frames == e["steps"]
    grounded = [e for e in doc["episodes"] if e["cell"]["policy"] == "grounded-geometric" and e["cell"]["mode"] == "full"]
    assert grounded and all(e["runtime"]["stages_ms"].get("segment", 0) > 0 for e in grounded)
    assert all(e["runtime"]["vlm_calls"] >= 1 for e in grounded)
    raw = [e for e in doc["episodes"] if e["cell"]["mode"] == "none"]
    assert len(raw) == 2 and all(e["abstained"] for e in raw)  # grounded-geometric has nothing to act on without grounding

    paths = report.render_report(tmp_path)
    for name in ("distractors", "absent_heatmap", "ablation", "runtime"):
        _valid_png(paths[name])
    assert "Failures" in paths["markdown"].read_text() and paths["html"].stat().st_size > 1000


# --- the studio's Evaluation tab (library side + the viser tab) -------------------------------------------
def test_evaluation_tab_lists_shows_and_opens_a_failed_episode(tmp_path: Path) -> None:
    import socket

    import viser

    from app.evaluation import NO_REPORT, EvaluationTab

    run = tmp_path / "run-a"
    run.mkdir()
    (run / "results.json").write_text(json.dumps(_synthetic_doc()))
    report.render_report(run)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    srv = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    opened: list[tuple[Path, int]] = []
    try:
        tab = EvaluationTab(srv, tmp_path, srv.gui.add_tab_group(), open_episode=lambda p, f: opened.append((p, f)))
        assert tab.refresh() == ["run-a"]
        rep = tab.show(run)
        assert rep is not None and "sim oracle" in tab.header_md.content
        assert "| grounded-geometric / sim |" in tab.tables_md.content and len(tab._images) == 4
        assert tab.failure_dd.value.endswith("#2 (seed 2)") and not tab.open_btn.disabled
        assert tab.open_selected() == (run / "recordings" / rep["failures"][0]["cell_id"] / "002.mcap", 7)
        assert opened == [(run / "recordings" / rep["failures"][0]["cell_id"] / "002.mcap", 7)]
        empty = EvaluationTab(srv, tmp_path / "nothing", srv.gui.add_tab_group())
        assert empty.report_dd.value == NO_REPORT and empty.open_selected() is None
    finally:
        srv.stop()
