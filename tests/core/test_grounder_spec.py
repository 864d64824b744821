"""GrounderSpec: one frozen, picklable description of a grounder, and the CLI flags that read it back."""

from __future__ import annotations

import argparse
import pickle

import pytest

from obeyed_core.cli import common
from obeyed_core.crossview import DEFAULT_CROSSVIEW
from obeyed_core.pipeline import (
    GateConfig,
    GrounderConfig,
    GrounderSpec,
    PerceptionGrounder,
    TrackerConfig,
)
from obeyed_core.tracking import MaskTracker


def _parse(argv: list[str], **kw: bool) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    common.add_grounder_args(p, **kw)
    p.add_argument("--ungated", action="store_true")
    return p.parse_args(argv)


def test_spec_pickles_and_keys_a_cache() -> None:
    spec = GrounderSpec(segmenter="tabletop", config=GrounderConfig(mode="rgb-only",
                                                                   tracker=TrackerConfig(max_missing=7)))
    back = pickle.loads(pickle.dumps(spec))
    assert back == spec and hash(back) == hash(spec)
    assert {spec: 1}[back] == 1
    with pytest.raises(AttributeError):
        spec.segmenter = "sim"  # type: ignore[misc]
    assert spec.describe()["config"]["tracker"]["max_missing"] == 7


def test_build_applies_tracker_and_gate_settings() -> None:
    spec = GrounderSpec(config=GrounderConfig(tracker=TrackerConfig(max_missing=3, stride=2),
                                              gate=GateConfig(confirm=5)))
    g = spec.build()
    try:
        assert isinstance(g, PerceptionGrounder) and g.config is spec.config
        session = g.begin("put the apple in the bin")
        for view in session._views.values():
            assert view.tracker.max_missing == 3 and view.tracker.stride == 2
            assert view.gate.confirm == 5
    finally:
        g.close()


def test_default_tracker_config_is_the_tracker_defaults_but_the_stride() -> None:
    t = TrackerConfig().build()
    ref = MaskTracker()
    assert (t.iou_threshold, t.max_missing, t.max_occluded) == (ref.iou_threshold, ref.max_missing, ref.max_occluded)
    assert t.stride == 4


def test_cli_defaults_are_the_library_defaults() -> None:
    assert common.grounder_spec(_parse([])) == GrounderSpec()
    assert GrounderConfig().crossview == DEFAULT_CROSSVIEW
    no_depth = common.grounder_spec(_parse([], depth=False))
    assert no_depth.depth == "sim"
    spec = common.grounder_spec(_parse(["--crossview", "geometric", "--mode", "none", "--ungated", "--vlm", "x"]))
    assert spec.config == GrounderConfig(mode="none", crossview="geometric", gated=False) and spec.vlm == "x"


def test_bad_config_is_refused_when_built() -> None:
    with pytest.raises(ValueError, match="unknown mode"):
        GrounderSpec(config=GrounderConfig(mode="nosuch")).build()  # type: ignore[arg-type]
