"""Scenario sampler for the paper's evaluation protocols (experiments section), on the SAPIEN tabletop.

A scenario is everything needed to rebuild one trial: which objects stand where, the background and the
instruction. Sampling is deterministic in its arguments (numpy `default_rng(seed)`), so a seed list is a
benchmark.

What every sampled scene guarantees (rejection sampling, bounded tries, `PlacementError` otherwise):
  * object centres inside `layout.WORKSPACE_X/Y`, random yaw;
  * footprint discs (`footprint_radius`) at least `layout.MIN_GAP` apart, and that far from the bin;
  * every object fully inside the base camera image;
  * the key objects (the target; the one object of "absent"; all three of "spatial") at least
    `MIN_VISIBLE_FRACTION` unoccluded in the base image (projected bounding boxes, nearer objects in front);
  * a top-down grasp of the target is free: with the gripper fully open (`GRIPPER_STROKE`) and closing along
    the target's local y axis (see objects.py), the two finger keep-out discs (radius `FINGER_CLEARANCE`,
    centred `FINGER_OFFSET` either side of the target) touch no other object's footprint. For "spatial" this
    holds for all three row objects, since any of them may be the target.
Spatial rows run along the base image's horizontal (the ground direction of the camera's x axis, +-
`ROW_JITTER`), spaced >= `ROW_MIN_SPACING`, and left / middle / right is read off the projected base image.

Why one module of ~400 lines: it is the sampler of the guarantees above, each one of its checks, so the checks
stay beside the rejection loop that retries on them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPoint, Polygon

from obeyed_core.robot.cell import BIN_SIZE
from obeyed_core.robot.gripper import GRIPPER_STROKE, PAD_WIDTH
from obeyed_core.sim import layout
from obeyed_core.sim.camera_model import base_camera_look_at, project_points
from obeyed_core.sim.objects import (
    BACKGROUNDS,
    SEEN_NAMES,
    UNSEEN_NAMES,
    footprint_radius,
    get_object,
)

__all__ = [
    "DISTRACTOR_COUNTS",
    "PROTOCOLS",
    "SPATIAL_WORDS",
    "TEMPLATES",
    "Placement",
    "PlacementError",
    "Scenario",
    "base_camera_look_at",
    "base_image_order",
    "fingers_clear",
    "finger_points",
    "visible_fraction",
    "make_instruction",
    "object_phrase",
    "sample_scenario",
    "spatial_phrase",
]

#: The paper's paraphrased instruction templates (experiments, "Language prompts").
TEMPLATES: tuple[str, ...] = (
    "place {obj} in the bin",
    "put {obj} into the bin",
    "pick up {obj} and place it in the bin",
    "grasp {obj} and drop it into the bin",
)
PROTOCOLS: tuple[str, ...] = ("distractors", "absent", "spatial", "unseen", "background")
#: Distractor levels of the paper's Fig. "distractor objects" (0 = the clean single-object setting).
DISTRACTOR_COUNTS: tuple[int, ...] = (0, 1, 4, 7)
SPATIAL_WORDS: tuple[str, ...] = ("left", "middle", "right")
#: Distractor count k per protocol when not given (unseen: the paper's one target + four distractors).
DEFAULT_K: dict[str, int] = {"distractors": 4, "absent": 0, "spatial": 2, "unseen": 4, "background": 0}

ROW_MIN_SPACING = 0.08  # centre to centre, metres
ROW_JITTER = math.radians(10.0)  # row direction wobble around the image horizontal
MIN_IMAGE_GAP_PX = 20.0  # left / middle / right must be unambiguous in the base image
IMAGE_MARGIN_PX = 4.0
MIN_VISIBLE_FRACTION = 0.6
FINGER_OFFSET = GRIPPER_STROKE / 2 + 0.01  # finger centre from the target axis when fully open
FINGER_CLEARANCE = PAD_WIDTH / 2 + 0.015  # keep-out radius around each finger
MAX_TRIES = 300  # per object (or per row)
MAX_RESTARTS = 60  # whole-scene resamples


class PlacementError(RuntimeError):
    """The sampler found no placement satisfying its guarantees within its bounded tries."""


@dataclass(frozen=True)
class Placement:
    """Where one object stands: its frame origin (bottom centre) at (x, y, 0) on the table, yaw about z (rad)."""

    name: str
    x: float
    y: float
    yaw: float


@dataclass
class Scenario:
    """One trial. `k` is the number of objects besides the target (absent: 0; spatial: the 2 other row objects).

    `target` is the object that should end in the bin (None for "absent": the right action is no pick);
    `queried` is what the instruction refers to: an object name, or the spatial word for "spatial".
    """

    protocol: str
    k: int
    background: str
    seed: int
    instruction: str
    target: str | None
    queried: str
    spatial: str | None
    placements: list[Placement] = field(default_factory=list)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.placements]

    def placement(self, name: str) -> Placement:
        for p in self.placements:
            if p.name == name:
                return p
        raise KeyError(f"{name!r} is not on the table (objects: {', '.join(self.names)})")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (plain str / int / float / None / lists)."""
        d = asdict(self)
        d["placements"] = [asdict(p) for p in self.placements]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scenario:
        keys = {"protocol", "k", "background", "seed", "instruction", "target", "queried", "spatial", "placements"}
        missing = keys - set(d)
        if missing:
            raise ValueError(f"scenario dict is missing {', '.join(sorted(missing))}")
        if d["protocol"] not in PROTOCOLS:
            raise ValueError(f"unknown protocol {d['protocol']!r}; known: {', '.join(PROTOCOLS)}")
        if d["background"] not in BACKGROUNDS:
            raise ValueError(f"unknown background {d['background']!r}; known: {', '.join(BACKGROUNDS)}")
        placements = []
        for p in d["placements"]:
            get_object(p["name"])  # unknown names fail here, not in the world
            placements.append(Placement(str(p["name"]), float(p["x"]), float(p["y"]), float(p["yaw"])))
        return cls(
            protocol=str(d["protocol"]),
            k=int(d["k"]),
            background=str(d["background"]),
            seed=int(d["seed"]),
            instruction=str(d["instruction"]),
            target=None if d["target"] is None else str(d["target"]),
            queried=str(d["queried"]),
            spatial=None if d["spatial"] is None else str(d["spatial"]),
            placements=placements,
        )


def object_phrase(name: str) -> str:
    """How an instruction names an object: "the ketchup bottle"."""
    return f"the {name}"


def spatial_phrase(word: str) -> str:
    if word not in SPATIAL_WORDS:
        raise ValueError(f"unknown spatial word {word!r}; known: {', '.join(SPATIAL_WORDS)}")
    return f"the {word} object"


def make_instruction(phrase: str, template: int) -> str:
    if not 0 <= template < len(TEMPLATES):
        raise ValueError(f"template index {template} outside 0..{len(TEMPLATES) - 1}")
    return TEMPLATES[template].format(obj=phrase)


# ----------------------------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class _Camera:
    K: np.ndarray
    T_world_cam: np.ndarray
    width: int
    height: int


def _base_camera() -> _Camera:
    K, T = base_camera_look_at()
    return _Camera(K, T, *layout.IMAGE_SIZE)


def _box_corners(p: Placement) -> np.ndarray:
    """The 8 corners (world) of the object's yawed bounding box."""
    dx, dy, h = get_object(p.name).dimensions
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    local = np.array([(sx * dx / 2, sy * dy / 2) for sx in (-1, 1) for sy in (-1, 1)])
    xy = local @ np.array([[c, s], [-s, c]]) + (p.x, p.y)
    return np.concatenate([np.c_[xy, np.zeros(4)], np.c_[xy, np.full(4, h)]])


def _image_polygon(p: Placement, cam: _Camera) -> tuple[Polygon, np.ndarray]:
    uv, _ = project_points(cam.K, cam.T_world_cam, _box_corners(p))
    return MultiPoint([tuple(q) for q in uv]).convex_hull, uv


def _centre_uv_depth(p: Placement, cam: _Camera) -> tuple[np.ndarray, float]:
    h = get_object(p.name).height
    uv, z = project_points(cam.K, cam.T_world_cam, np.array([[p.x, p.y, h / 2]]))
    return uv[0], float(z[0])


def base_image_order(placements: list[Placement]) -> list[str]:
    """Object names sorted left to right as their centres appear in the base camera image."""
    cam = _base_camera()
    return [p.name for p in sorted(placements, key=lambda p: float(_centre_uv_depth(p, cam)[0][0]))]


def _in_image(p: Placement, cam: _Camera) -> bool:
    _, uv = _image_polygon(p, cam)
    m = IMAGE_MARGIN_PX
    return bool(np.all((uv[:, 0] >= m) & (uv[:, 0] <= cam.width - m) & (uv[:, 1] >= m) & (uv[:, 1] <= cam.height - m)))


def visible_fraction(p: Placement, others: list[Placement], cam: _Camera | None = None) -> float:
    """Share of p's projected box not covered by the projected boxes of objects nearer the (base) camera."""
    cam = cam or _base_camera()
    poly, _ = _image_polygon(p, cam)
    depth = _centre_uv_depth(p, cam)[1]
    front = [_image_polygon(o, cam)[0] for o in others if _centre_uv_depth(o, cam)[1] < depth]
    if not front or poly.area <= 0:
        return 1.0
    return 1.0 - poly.intersection(shapely.union_all(front)).area / poly.area


def _clear_of_bin(x: float, y: float, r: float) -> bool:
    gx = abs(x - layout.BIN_CENTER[0]) - BIN_SIZE[0] / 2
    gy = abs(y - layout.BIN_CENTER[1]) - BIN_SIZE[1] / 2
    return math.hypot(max(gx, 0.0), max(gy, 0.0)) > r + layout.MIN_GAP  # 0 inside the rectangle


def _in_workspace(x: float, y: float) -> bool:
    return layout.WORKSPACE_X[0] <= x <= layout.WORKSPACE_X[1] and layout.WORKSPACE_Y[0] <= y <= layout.WORKSPACE_Y[1]


def _apart(a: Placement, b: Placement) -> bool:
    ra, rb = footprint_radius(get_object(a.name)), footprint_radius(get_object(b.name))
    return math.hypot(a.x - b.x, a.y - b.y) > ra + rb + layout.MIN_GAP


def finger_points(p: Placement) -> np.ndarray:
    """World xy (2 x 2) of the open fingers' centres in a top-down grasp closing along p's local y axis."""
    closing = np.array([-math.sin(p.yaw), math.cos(p.yaw)])
    return np.array([p.x, p.y]) + np.outer((1.0, -1.0), FINGER_OFFSET * closing)


def fingers_clear(target: Placement, others: list[Placement]) -> bool:
    """No other footprint inside the target's finger keep-out discs."""
    pts = finger_points(target)
    for o in others:
        r = footprint_radius(get_object(o.name)) + FINGER_CLEARANCE
        if np.any(np.hypot(pts[:, 0] - o.x, pts[:, 1] - o.y) <= r):
            return False
    return True


def _fits(cand: Placement, placed: list[Placement], target: Placement | None, cam: _Camera) -> bool:
    r = footprint_radius(get_object(cand.name))
    if not (_in_workspace(cand.x, cand.y) and _clear_of_bin(cand.x, cand.y, r)):
        return False
    if not all(_apart(cand, q) for q in placed):
        return False
    if target is not None and target is not cand and not fingers_clear(target, [cand]):
        return False
    return _in_image(cand, cam)


# ----------------------------------------------------------------------------------------------- sampling


def _scatter(names: list[str], rng: np.random.Generator, *, has_target: bool, context: str) -> list[Placement]:
    """Random non-overlapping placements; names[0] is the target (if has_target) or the key object."""
    cam = _base_camera()
    for _ in range(MAX_RESTARTS):
        placed: list[Placement] = []
        target: Placement | None = None
        for name in names:
            for _ in range(MAX_TRIES):
                cand = Placement(
                    name,
                    float(rng.uniform(*layout.WORKSPACE_X)),
                    float(rng.uniform(*layout.WORKSPACE_Y)),
                    float(rng.uniform(-math.pi, math.pi)),
                )
                if _fits(cand, placed, target, cam):
                    placed.append(cand)
                    if has_target and target is None:
                        target = cand
                    break
            else:
                break
        if len(placed) == len(names) and visible_fraction(placed[0], placed[1:], cam) >= MIN_VISIBLE_FRACTION:
            return placed
    raise PlacementError(f"{context}: no valid placement of {len(names)} objects in {MAX_RESTARTS} restarts")


def _row_direction() -> np.ndarray:
    """Unit ground vector along the base image's x axis (a line along it projects horizontally)."""
    _, T = base_camera_look_at()
    x = T[:2, 0]
    return x / np.linalg.norm(x)


def _row(names: list[str], rng: np.random.Generator, *, context: str) -> list[Placement]:
    """Three objects in a row running left-right in the base image, in the given (random) order."""
    cam = _base_camera()
    base_dir = _row_direction()
    radii = [footprint_radius(get_object(n)) for n in names]
    for _ in range(MAX_TRIES):
        a = rng.uniform(-ROW_JITTER, ROW_JITTER)
        u = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) @ base_dir
        gaps = [
            max(ROW_MIN_SPACING, radii[i] + radii[i + 1] + layout.MIN_GAP) + rng.uniform(0.0, 0.04)
            for i in range(len(names) - 1)
        ]
        offsets = np.concatenate([[0.0], np.cumsum(gaps)])
        offsets -= offsets.mean()
        centre = np.array([rng.uniform(*layout.WORKSPACE_X), rng.uniform(*layout.WORKSPACE_Y)])
        xy = centre + np.outer(offsets, u)
        placed: list[Placement] = []
        for name, (x, y) in zip(names, xy, strict=True):
            cand = Placement(name, float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
            if not _fits(cand, placed, None, cam):
                break
            placed.append(cand)
        if len(placed) != len(names):
            continue
        # Any row object may be the target: find each a yaw whose fingers clear its neighbours.
        for i in range(len(placed)):
            others = placed[:i] + placed[i + 1 :]
            for _ in range(30):
                if fingers_clear(placed[i], others):
                    break
                placed[i] = Placement(placed[i].name, placed[i].x, placed[i].y, float(rng.uniform(-math.pi, math.pi)))
        if not all(fingers_clear(p, placed[:i] + placed[i + 1 :]) for i, p in enumerate(placed)):
            continue
        us = sorted(float(_centre_uv_depth(p, cam)[0][0]) for p in placed)
        if min(np.diff(us)) < MIN_IMAGE_GAP_PX:
            continue
        if all(
            visible_fraction(p, placed[:i] + placed[i + 1 :], cam) >= MIN_VISIBLE_FRACTION
            for i, p in enumerate(placed)
        ):
            return placed
    raise PlacementError(f"{context}: no valid row of {len(names)} objects in {MAX_TRIES} tries")


def _check_k(protocol: str, k: int | None) -> int:
    if k is None:
        return DEFAULT_K[protocol]
    if isinstance(k, bool) or not isinstance(k, int | np.integer):
        raise ValueError(f"k must be an int, got {k!r}")
    k = int(k)
    if protocol == "distractors":
        allowed: tuple[int, ...] = DISTRACTOR_COUNTS
    elif protocol == "unseen":
        allowed = tuple(range(len(UNSEEN_NAMES)))
    else:
        allowed = (DEFAULT_K[protocol],)
    if k not in allowed:
        raise ValueError(f"protocol {protocol!r}: k must be one of {allowed}, got {k}")
    return k


def sample_scenario(protocol: str, *, k: int | None = None, background: str | None = None, seed: int) -> Scenario:
    """Sample one trial of a protocol; same arguments, same scenario.

    distractors: a seen target + k seen distractors (k in DISTRACTOR_COUNTS, default 4).
    absent: one seen object on the table; the instruction names a different seen object; target None.
    spatial: three seen objects in a row; "the left / middle / right object" as seen in the base image.
    unseen: an unseen target + k unseen distractors (default 4, at most 6).
    background: one seen target on a shifted background (one of the four non-"none", sampled if not given).
    `background` may be given for any protocol (default "none").
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    k = _check_k(protocol, k)
    if background is not None and background not in BACKGROUNDS:
        raise ValueError(f"unknown background {background!r}; known: {', '.join(BACKGROUNDS)}")
    if protocol == "background" and background == "none":
        raise ValueError("protocol 'background' needs a shifted background, not 'none'")
    seed = int(seed)
    rng = np.random.default_rng(seed)
    context = f"{protocol} k={k} seed={seed}"
    template = int(rng.integers(len(TEMPLATES)))
    if protocol == "background" and background is None:
        shifted = [b for b in BACKGROUNDS if b != "none"]
        background = shifted[int(rng.integers(len(shifted)))]
    background = background or "none"

    def scenario(instruction: str, target: str | None, queried: str, spatial: str | None, pl: list) -> Scenario:
        return Scenario(protocol, k, background, seed, instruction, target, queried, spatial, pl)

    if protocol in ("distractors", "unseen", "background"):
        pool = UNSEEN_NAMES if protocol == "unseen" else SEEN_NAMES
        names = [str(n) for n in rng.choice(pool, k + 1, replace=False)]
        placements = _scatter(names, rng, has_target=True, context=context)
        return scenario(make_instruction(object_phrase(names[0]), template), names[0], names[0], None, placements)
    if protocol == "absent":
        present, named = (str(n) for n in rng.choice(SEEN_NAMES, 2, replace=False))
        placements = _scatter([present], rng, has_target=False, context=context)
        return scenario(make_instruction(object_phrase(named), template), None, named, None, placements)
    # spatial
    names = [str(n) for n in rng.choice(SEEN_NAMES, 3, replace=False)]  # a random order along the row
    word = SPATIAL_WORDS[int(rng.integers(len(SPATIAL_WORDS)))]
    placements = _row(names, rng, context=context)
    target = base_image_order(placements)[SPATIAL_WORDS.index(word)]
    return scenario(make_instruction(spatial_phrase(word), template), target, word, word, placements)
