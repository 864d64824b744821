"""EpisodeMeta / Outcome: one typed record for every recording, and old recordings still open."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from obeyed_core.episode.meta import EpisodeMeta, Outcome
from obeyed_core.record import EpisodeReader, list_episodes
from obeyed_core.record.writer import EpisodeRecorder


def test_meta_and_outcome_round_trip_through_dicts() -> None:
    m = EpisodeMeta(protocol="absent", k=0, seed=3, instruction="x", target=None, policy="teleop",
                    controller="teleop", control_hz=10.0, max_steps=50, image_size=(720, 540),
                    scenario={"protocol": "absent"}, extra={"batch_source": "a.mcap"})
    assert EpisodeMeta.from_dict(m.to_dict()) == m
    o = Outcome(success=False, steps=50, reason="cut at limit: not done after 50 steps", in_bin=("can",),
                ended_by="cut at limit", cut_at_limit=True, controller="teleop")
    assert Outcome.from_dict(o.to_dict()) == o


def test_old_field_names_are_read() -> None:
    old_sim = {"protocol": "distractors", "k": 4, "seed": 1, "policy": "expert", "fps": 5.0, "vlm": ""}
    assert EpisodeMeta.from_dict(old_sim).control_hz == 5.0 and "fps" not in EpisodeMeta.from_dict(old_sim).extra
    old_studio = {"ended_by": "reset by operator", "abstained": False, "controller": "teleop", "success": False,
                  "reason": "can is not in the bin", "in_bin": [], "steps": 12, "policy_reason": "x"}
    o = Outcome.from_dict(old_studio)
    assert o.ended_by == "reset by operator" and o.steps == 12 and o.policy_reason == "x" and not o.cut_at_limit


def test_recordings_written_with_the_old_field_names_still_open(tmp_path: Path) -> None:
    from test_writer import synthetic_step

    from app.rollouts import episode_markdown

    sim = {"scenario": {"protocol": "absent"}, "protocol": "absent", "k": 0, "background": "none", "seed": 2,
           "instruction": "put the can in the bin", "target": None, "policy": "expert", "vlm": "", "fps": 10.0}
    studio = {"protocol": "distractors", "k": 1, "seed": 3, "policy": "teleop", "controller": "teleop",
              "control_hz": 10.0, "image_size": [64, 48], "source": "obeyed studio"}
    for name, meta, outcome in (
        ("sim", sim, {"success": True, "abstained": True, "steps": 1, "target": None, "reason": "abstained",
                      "in_bin": []}),
        ("studio", studio, {"ended_by": "ended by operator", "abstained": False, "controller": "teleop",
                            "success": False, "reason": "can is not in the bin", "in_bin": []}),
    ):
        with EpisodeRecorder(tmp_path / f"{name}.mcap", meta, background=False) as rec:
            obs, g = synthetic_step(0)
            rec.add_step(0.0, obs, g, np.zeros(7))
            rec.finish(outcome)
    rows = {r.name: r for r in list_episodes(tmp_path)}
    assert rows["sim"].protocol == "absent" and rows["sim"].seed == 2 and rows["sim"].policy == "expert"
    assert rows["studio"].k == 1 and rows["studio"].policy == "teleop"
    with EpisodeReader(tmp_path / "sim.mcap") as ep:
        assert EpisodeMeta.from_dict(ep.meta).control_hz == 10.0
        assert Outcome.from_dict(ep.outcome).abstained
        assert "success: abstained" in episode_markdown(tmp_path / "sim.mcap", ep)
    with EpisodeReader(tmp_path / "studio.mcap") as ep:
        text = episode_markdown(tmp_path / "studio.mcap", ep)
        assert "failure: can is not in the bin (ended by ended by operator)" in text and "(teleop)" in text


def test_the_typed_records_are_what_a_new_recording_stores(tmp_path: Path) -> None:
    from test_writer import synthetic_step

    meta = EpisodeMeta(protocol="absent", seed=1, policy="scripted expert", max_steps=9)
    with EpisodeRecorder(tmp_path / "new.mcap", meta, background=False) as rec:
        obs, g = synthetic_step(0)
        rec.add_step(0.0, obs, g, np.zeros(7))
        rec.finish(Outcome(success=True, abstained=True, steps=1, reason="abstained", ended_by="policy done"))
    with EpisodeReader(tmp_path / "new.mcap") as ep:
        assert EpisodeMeta.from_dict(ep.meta) == EpisodeMeta.from_dict(meta.to_dict() | {
            "format": ep.meta["format"], "start_time_ns": ep.meta["start_time_ns"]})
        assert Outcome.from_dict(ep.outcome).ended_by == "policy done"


def test_meta_names_the_segmenter_and_old_recordings_read_as_unknown() -> None:
    m = EpisodeMeta(protocol="distractors", k=4, policy="expert", segmenter="tabletop")
    assert m.to_dict()["segmenter"] == "tabletop"
    assert EpisodeMeta.from_dict(m.to_dict()).segmenter == "tabletop"
    old = EpisodeMeta.from_dict({"protocol": "distractors", "k": 4, "policy": "expert"})
    assert old.segmenter == "" and "segmenter" not in old.extra
