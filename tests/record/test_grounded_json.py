"""The one GroundedObservation serialiser: dict round trip, JSON, the schema, recorder -> reader, and the
records written before the gate fields existed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import synthetic_episode as synth

from obeyed_core.grounded_json import GroundingRecord, ViewRecord, grounded_to_dict
from obeyed_core.io import read_selections, selections_dict
from obeyed_core.record import EpisodeReader, EpisodeRecorder
from obeyed_core.record import foxglove as fg
from obeyed_core.types import Selection

#: A /grounding message exactly as recordings made before the gate fields were written hold it.
OLD_MESSAGE = {
    "timestamp": {"sec": 0, "nsec": 100000000}, "instruction": "put the coke can in the bin",
    "names": ["coke can", "bin"], "rejected": False, "reason": "", "regrounded": True, "vlm_calls": 2,
    "vlm_label": "sim oracle", "timings_ms": {"segment": 2.5},
    "views": {"base": {"marks": {"coke can": [1], "bin": [2]}, "selected": [1, 2], "source": "sim oracle",
                       "confidence": {"coke can": 0.9}, "raw": "{}", "proposals": 3},
              "wrist": {"marks": {"coke can": [], "bin": [1]}, "selected": [1], "source": "tracked",
                        "confidence": {}, "raw": "", "proposals": 1}},
}


def _grounded():  # noqa: ANN202
    _, g = synth.synthetic_step(0)
    g.gate_reason = "wrist: new object track 4"
    g.gate_state = {"base": "tracked", "wrist": "lost"}
    g.lost_names = {"base": [], "wrist": ["coke can"]}
    g.rejected, g.reason = True, "nothing to grasp"
    return g


def test_round_trip_through_json_keeps_every_field() -> None:
    g = _grounded()
    d = grounded_to_dict(g)
    back = GroundingRecord.from_dict(json.loads(json.dumps(d)))
    assert back == GroundingRecord.of(g)
    assert back.to_dict() == d
    assert back.selection("base") == g.base.selection and back.views["wrist"].proposals == len(g.wrist.proposals)
    assert (back.gate_state, back.lost_names, back.gate_reason) == (g.gate_state, g.lost_names, g.gate_reason)
    assert (back.rejected, back.reason, back.vlm_calls, back.timings_ms) == (True, "nothing to grasp", 1, g.timings.ms)
    assert d["views"]["base"]["selected"] == [1, 2]


def test_the_recorded_message_matches_its_schema() -> None:
    msg = {"timestamp": fg.stamp(0), **grounded_to_dict(_grounded())}
    assert fg.validate(msg, fg.schema(fg.GROUNDING)) == []
    assert fg.validate(OLD_MESSAGE, fg.schema(fg.GROUNDING)) == []


def test_old_records_read_with_empty_gate_fields() -> None:
    r = GroundingRecord.from_dict(OLD_MESSAGE)
    assert r.names == ["coke can", "bin"] and r.regrounded and r.vlm_calls == 2
    assert r.views["base"] == ViewRecord(Selection({"coke can": [1], "bin": [2]}, "sim oracle", {"coke can": 0.9},
                                                   "{}"), 3)
    assert r.selection("wrist").marks == {"coke can": [], "bin": [1]}
    assert (r.gate_state, r.lost_names, r.gate_reason) == ({}, {}, "")
    assert GroundingRecord.from_dict({"names": [], "views": {}}).selection("base").marks == {}


def test_recorder_and_reader_agree(tmp_path: Path) -> None:
    obs, _ = synth.synthetic_step(0)
    g = _grounded()
    path = tmp_path / "ep.mcap"
    with EpisodeRecorder(path, synth.META) as rec:
        rec.add_step(0.0, obs, g, np.r_[obs.q[:6], 1.0])
        rec.finish({"success": True, "abstained": False, "reason": ""})
    with EpisodeReader(path) as ep:
        assert ep.frame(0).grounding == GroundingRecord.of(g)


def test_selections_json_is_the_grounding_record_and_reads_back(tmp_path: Path) -> None:
    g = _grounded()
    path = tmp_path / "selections.json"
    path.write_text(json.dumps(selections_dict(g, ['{"coke can": [1]}'])))
    record, replies = read_selections(path)
    assert record == GroundingRecord.of(g) and replies == ['{"coke can": [1]}']


#: A selections.json as `obeyed ground` wrote it before the file held the grounding record.
FLAT_SELECTIONS = {
    "names": ["coke can", "bin"], "base": {"coke can": [1], "bin": [2]}, "wrist": {"coke can": [3], "bin": []},
    "rejected": False, "reason": "", "vlm": "sim oracle", "raw": ["{...}"],
    "confidence": {"base": {"coke can": 0.9}, "wrist": {}}, "source": {"base": "sim oracle", "wrist": "tracked"},
}


def test_a_selections_json_in_the_flat_layout_still_reads(tmp_path: Path) -> None:
    path = tmp_path / "selections.json"
    path.write_text(json.dumps(FLAT_SELECTIONS))
    record, replies = read_selections(path)
    assert record.names == ["coke can", "bin"] and record.vlm_label == "sim oracle" and replies == ["{...}"]
    assert record.selection("base") == Selection({"coke can": [1], "bin": [2]}, "sim oracle", {"coke can": 0.9})
    assert record.selection("wrist") == Selection({"coke can": [3], "bin": []}, "tracked", {})


@pytest.mark.parametrize("text", ["not json", "[1, 2]", '{"names": 3, "views": {}}'])
def test_a_bad_selections_json_is_a_value_error_naming_the_file(tmp_path: Path, text: str) -> None:
    path = tmp_path / "selections.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="selections.json"):
        read_selections(path)
