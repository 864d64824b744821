"""Scenario sampler: the paper's protocols, placement guarantees, spatial order in the base image."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from obeyed_core.robot.cell import BIN_SIZE
from obeyed_core.sim import layout, scenarios
from obeyed_core.sim.camera_model import intrinsics_from_fovy, look_at_opencv, project_points
from obeyed_core.sim.objects import BACKGROUNDS, SEEN_NAMES, UNSEEN_NAMES, footprint_radius, get_object
from obeyed_core.sim.scenarios import (
    DISTRACTOR_COUNTS,
    MIN_VISIBLE_FRACTION,
    PROTOCOLS,
    ROW_MIN_SPACING,
    SPATIAL_WORDS,
    TEMPLATES,
    Placement,
    PlacementError,
    Scenario,
    base_camera_look_at,
    base_image_order,
    finger_points,
    fingers_clear,
    make_instruction,
    sample_scenario,
    visible_fraction,
)

SEEDS = range(12)


def _instruction_phrase(instruction: str) -> str:
    """The {obj} part of an instruction, asserting it follows one of the templates."""
    for t in TEMPLATES:
        head, tail = t.split("{obj}")
        if instruction.startswith(head) and instruction.endswith(tail):
            return instruction[len(head) : len(instruction) - len(tail)]
    raise AssertionError(f"{instruction!r} follows no template")


def _check_layout(s: Scenario) -> None:
    """The sampler's placement guarantees, recomputed independently."""
    assert len(set(s.names)) == len(s.names)
    for p in s.placements:
        assert layout.WORKSPACE_X[0] <= p.x <= layout.WORKSPACE_X[1]
        assert layout.WORKSPACE_Y[0] <= p.y <= layout.WORKSPACE_Y[1]
        assert -math.pi <= p.yaw <= math.pi
        r = footprint_radius(get_object(p.name))
        bx, by = layout.BIN_CENTER
        nearest = np.clip([p.x, p.y], [bx - BIN_SIZE[0] / 2, by - BIN_SIZE[1] / 2],
                          [bx + BIN_SIZE[0] / 2, by + BIN_SIZE[1] / 2])  # fmt: skip
        assert np.hypot(p.x - nearest[0], p.y - nearest[1]) > r + layout.MIN_GAP
    for a, b in itertools.combinations(s.placements, 2):
        ra, rb = footprint_radius(get_object(a.name)), footprint_radius(get_object(b.name))
        assert math.hypot(a.x - b.x, a.y - b.y) > ra + rb + layout.MIN_GAP, (a.name, b.name)
    K, T = base_camera_look_at()
    w, h = layout.IMAGE_SIZE
    for p in s.placements:
        top = np.array([[p.x, p.y, get_object(p.name).height]])
        uv, z = project_points(K, T, np.r_[top, [[p.x, p.y, 0.0]]])
        assert np.all(z > 0) and np.all((uv >= 0) & (uv <= (w, h)))
    if s.target is not None:
        t = s.placement(s.target)
        others = [p for p in s.placements if p.name != s.target]
        assert fingers_clear(t, others)
        assert visible_fraction(t, others) >= MIN_VISIBLE_FRACTION


# ----------------------------------------------------------------------------------------------- camera


def test_base_camera_is_an_opencv_look_at() -> None:
    K, T = base_camera_look_at()
    w, h = layout.IMAGE_SIZE
    np.testing.assert_allclose(K, intrinsics_from_fovy(layout.FOVY_DEG, w, h))
    assert K[1, 1] == pytest.approx((h / 2) / math.tan(math.radians(layout.FOVY_DEG) / 2))
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(T[:3, 3], layout.BASE_CAMERA_EYE)
    uv, z = project_points(K, T, layout.BASE_CAMERA_TARGET[None])
    np.testing.assert_allclose(uv[0], (w / 2, h / 2), atol=1e-9)
    assert z[0] > 0
    # World up is image up; the robot's right (-y) is image right for a camera looking along +x.
    tgt = layout.BASE_CAMERA_TARGET
    uv, _ = project_points(K, T, np.array([tgt + (0, 0, 0.1), tgt + (0, -0.1, 0)]))
    assert uv[0, 1] < h / 2 and uv[1, 0] > w / 2
    with pytest.raises(ValueError):
        look_at_opencv(np.zeros(3), np.array([0.0, 0.0, -1.0]))


# ----------------------------------------------------------------------------------------------- protocols


@pytest.mark.parametrize("k", DISTRACTOR_COUNTS)
def test_distractors_protocol(k: int) -> None:
    for seed in SEEDS:
        s = sample_scenario("distractors", k=k, seed=seed)
        assert (s.protocol, s.k, s.background, s.seed, s.spatial) == ("distractors", k, "none", seed, None)
        assert len(s.placements) == k + 1 and set(s.names) <= set(SEEN_NAMES)
        assert s.target in s.names and s.queried == s.target
        assert _instruction_phrase(s.instruction) == f"the {s.target}"
        _check_layout(s)
    assert sample_scenario("distractors", seed=0).k == 4  # the default level


def test_absent_protocol_names_an_object_not_on_the_table() -> None:
    named = set()
    for seed in SEEDS:
        s = sample_scenario("absent", seed=seed)
        assert s.target is None and s.k == 0 and len(s.placements) == 1
        assert s.queried in SEEN_NAMES and s.queried not in s.names and s.names[0] in SEEN_NAMES
        phrase = _instruction_phrase(s.instruction)
        assert phrase == f"the {s.queried}" and all(n not in s.instruction for n in s.names)
        _check_layout(s)
        named.add(s.queried)
    assert len(named) > 3


def test_spatial_protocol_orders_left_to_right_in_the_base_image() -> None:
    K, T = base_camera_look_at()
    words = set()
    for seed in range(30):
        s = sample_scenario("spatial", seed=seed)
        assert s.k == 2 and len(s.placements) == 3 and set(s.names) <= set(SEEN_NAMES)
        assert s.spatial in SPATIAL_WORDS and s.queried == s.spatial
        assert _instruction_phrase(s.instruction) == f"the {s.spatial} object"
        centres = np.array([[p.x, p.y, get_object(p.name).height / 2] for p in s.placements])
        uv, _ = project_points(K, T, centres)
        order = np.argsort(uv[:, 0])
        assert s.target == s.placements[order[SPATIAL_WORDS.index(s.spatial)]].name
        assert base_image_order(s.placements) == [s.placements[i].name for i in order]
        assert np.all(np.diff(uv[order, 0]) >= scenarios.MIN_IMAGE_GAP_PX)
        span = uv[order[-1]] - uv[order[0]]
        assert abs(math.degrees(math.atan2(span[1], span[0]))) < 30  # runs left-right in the image
        xy = centres[order, :2]
        assert np.all(np.linalg.norm(np.diff(xy, axis=0), axis=1) >= ROW_MIN_SPACING - 1e-9)
        _check_layout(s)
        for p in s.placements:  # any of the three may be asked for: all graspable and visible
            others = [o for o in s.placements if o is not p]
            assert fingers_clear(p, others) and visible_fraction(p, others) >= MIN_VISIBLE_FRACTION
        words.add(s.spatial)
    assert words == set(SPATIAL_WORDS)


def test_unseen_protocol_uses_only_unseen_objects() -> None:
    for seed in SEEDS:
        s = sample_scenario("unseen", seed=seed)
        assert s.k == 4 and len(s.placements) == 5 and set(s.names) <= set(UNSEEN_NAMES)
        assert s.target in UNSEEN_NAMES and _instruction_phrase(s.instruction) == f"the {s.target}"
        _check_layout(s)
    assert len(sample_scenario("unseen", k=6, seed=1).placements) == 7


def test_background_protocol() -> None:
    seen_bgs = set()
    for seed in range(20):
        s = sample_scenario("background", seed=seed)
        assert s.background in BACKGROUNDS and s.background != "none"
        assert len(s.placements) == 1 and s.target == s.names[0] and s.target in SEEN_NAMES
        _check_layout(s)
        seen_bgs.add(s.background)
    assert len(seen_bgs) >= 3
    assert sample_scenario("background", background="papers", seed=3).background == "papers"
    assert sample_scenario("distractors", k=1, background="backdrop", seed=3).background == "backdrop"


def test_templates_are_the_papers_four() -> None:
    assert TEMPLATES == (
        "place {obj} in the bin",
        "put {obj} into the bin",
        "pick up {obj} and place it in the bin",
        "grasp {obj} and drop it into the bin",
    )
    used = {_instruction_phrase(sample_scenario("distractors", k=0, seed=s).instruction) for s in range(40)}
    assert len(used) > 1
    firsts = {sample_scenario("distractors", k=0, seed=s).instruction.split(" the ")[0] for s in range(40)}
    assert len(firsts) == 4  # every template gets used
    assert make_instruction("the ketchup bottle", 2) == "pick up the ketchup bottle and place it in the bin"


# ----------------------------------------------------------------------------------------------- determinism, I/O


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_deterministic_in_the_seed(protocol: str) -> None:
    a = sample_scenario(protocol, seed=5).to_dict()
    assert sample_scenario(protocol, seed=5).to_dict() == a
    others = [sample_scenario(protocol, seed=s).to_dict()["placements"] for s in (6, 7, 8)]
    assert all(o != a["placements"] for o in others)


def test_json_round_trip() -> None:
    for protocol in PROTOCOLS:
        s = sample_scenario(protocol, seed=11)
        back = Scenario.from_dict(json.loads(json.dumps(s.to_dict())))
        assert back == s
    d = sample_scenario("distractors", seed=1).to_dict()
    del d["queried"]
    with pytest.raises(ValueError, match="missing"):
        Scenario.from_dict(d)
    d = sample_scenario("distractors", seed=1).to_dict()
    d["placements"][0]["name"] = "banana"
    with pytest.raises(ValueError, match="unknown object"):
        Scenario.from_dict(d)


@pytest.mark.parametrize(
    ("protocol", "kwargs", "match"),
    [
        ("pour", {}, "unknown protocol"),
        ("distractors", {"k": 2}, "k must be one of"),
        ("distractors", {"k": 8}, "k must be one of"),
        ("distractors", {"k": 1.0}, "k must be an int"),
        ("absent", {"k": 1}, "k must be one of"),
        ("spatial", {"k": 3}, "k must be one of"),
        ("unseen", {"k": 7}, "k must be one of"),
        ("distractors", {"background": "jungle"}, "unknown background"),
        ("background", {"background": "none"}, "shifted background"),
    ],
)
def test_bad_arguments_raise(protocol: str, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        sample_scenario(protocol, seed=0, **kwargs)


def test_bad_seed_raises() -> None:
    for seed in (-1, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            sample_scenario("distractors", seed=seed)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------- guarantees


def test_fingers_clear_detects_an_object_in_the_fingers_way() -> None:
    target = Placement("food can", 0.7, 0.0, 0.0)  # yaw 0: fingers close along world y
    pts = finger_points(target)
    np.testing.assert_allclose(sorted(pts[:, 1]), [-scenarios.FINGER_OFFSET, scenarios.FINGER_OFFSET])
    r_can = footprint_radius(get_object("food can"))
    gap = 2 * r_can + layout.MIN_GAP + 0.01  # far enough for the footprints, not for the fingers
    assert not fingers_clear(target, [Placement("food can", 0.7, gap, 0.0)])
    assert fingers_clear(target, [Placement("food can", 0.7 + gap, 0.0, 0.0)])  # beside, not in the way
    turned = Placement("food can", 0.7, 0.0, math.pi / 2)
    assert fingers_clear(turned, [Placement("food can", 0.7, gap, 0.0)])


def test_visible_fraction_sees_occlusion() -> None:
    K, T = base_camera_look_at()
    back = Placement("spice bottle", 0.85, 0.0, 0.0)
    # Put a tall bottle on the camera ray to the spice bottle, nearer the camera.
    eye = layout.BASE_CAMERA_EYE
    d = np.array([back.x, back.y, 0.05]) - eye
    t = (0.06 - eye[2]) / d[2] * 0.5 + 0.5  # a point along the ray, well in front
    front_xy = eye[:2] + t * d[:2]
    front = Placement("green oil bottle", float(front_xy[0]), float(front_xy[1]), 0.0)
    assert visible_fraction(back, [front]) < 0.5
    assert visible_fraction(front, [back]) == 1.0  # the farther object hides nothing
    assert visible_fraction(back, []) == 1.0


def test_impossible_layout_raises_placement_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(layout, "WORKSPACE_X", (0.70, 0.72))
    monkeypatch.setattr(layout, "WORKSPACE_Y", (-0.10, -0.08))
    monkeypatch.setattr(scenarios, "MAX_RESTARTS", 3)
    monkeypatch.setattr(scenarios, "MAX_TRIES", 20)
    with pytest.raises(PlacementError, match="distractors k=7 seed=0"):
        sample_scenario("distractors", k=7, seed=0)
    with pytest.raises(PlacementError, match="spatial"):
        sample_scenario("spatial", seed=0)


def test_sampler_keeps_its_guarantees_over_many_seeds() -> None:
    for seed in range(40):
        _check_layout(sample_scenario("distractors", k=7, seed=1000 + seed))
