"""What every recording says about its episode: `EpisodeMeta` (written first) and `Outcome` (at the end).

Both are frozen and round-trip through plain dicts (the MCAP metadata records "episode" and "outcome").
Reading is tolerant so that recordings written before these types existed still open: the sim recorder
wrote the control rate as `fps`, the studio as `control_hz`; the studio's outcomes had `ended_by` and
`policy_reason`, the CLI's `steps` and `target`. Unknown keys are kept in `extra`, never dropped.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

#: The paper's control rate, used when an old recording does not say.
DEFAULT_CONTROL_HZ = 10.0


def _known(cls: type, d: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    names = {f.name for f in fields(cls)} - {"extra"}
    return {k: v for k, v in d.items() if k in names}, {k: v for k, v in d.items() if k not in names}


def _opt_int(v: Any) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


@dataclass(frozen=True)
class EpisodeMeta:
    """The episode's scenario, task, controller and recording rate.

    Attributes:
        scenario: the scenario as `Scenario.to_dict()` (placements included), {} when unknown.
        controller: "policy" or "teleop" (who drove the arm).
        control_hz: steps per second of the recording (old files: `fps`).
        max_steps: the step limit the episode ran under (0: unknown).
        image_size: [width, height] of the camera images, when known.
        segmenter: the spec of the segmenter whose proposals the episode was grounded with ("sim",
            "tabletop", "yolo:PATH"); "" when nothing was grounded or the recording predates the field.
    """

    protocol: str = ""
    k: int | None = None
    background: str = ""
    seed: int | None = None
    instruction: str = ""
    target: str | None = None
    policy: str = ""
    controller: str = "policy"
    vlm: str = ""
    segmenter: str = ""
    source: str = ""
    control_hz: float = DEFAULT_CONTROL_HZ
    max_steps: int = 0
    image_size: tuple[int, int] | None = None
    scenario: Mapping[str, Any] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def for_scenario(cls, scenario: Any, **kw: Any) -> EpisodeMeta:
        """Meta of an episode of `scenario` (a sim Scenario); `kw` fills or overrides the other fields."""
        base: dict[str, Any] = dict(protocol=scenario.protocol, k=scenario.k, background=scenario.background or "",
                                    seed=scenario.seed, instruction=scenario.instruction, target=scenario.target,
                                    scenario=scenario.to_dict())
        return cls(**(base | kw))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        extra = d.pop("extra")
        d["image_size"] = list(self.image_size) if self.image_size is not None else None
        return {**extra, **d}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> EpisodeMeta:
        known, extra = _known(cls, dict(d or {}))
        hz = known.get("control_hz", extra.pop("fps", DEFAULT_CONTROL_HZ))
        size = known.get("image_size")
        scenario = known.get("scenario")
        return cls(
            protocol=str(known.get("protocol") or ""), k=_opt_int(known.get("k")),
            background=str(known.get("background") or ""), seed=_opt_int(known.get("seed")),
            instruction=str(known.get("instruction") or ""),
            target=str(known["target"]) if known.get("target") is not None else None,
            policy=str(known.get("policy") or ""), controller=str(known.get("controller") or "policy"),
            vlm=str(known.get("vlm") or ""), segmenter=str(known.get("segmenter") or ""),
            source=str(known.get("source") or ""),
            control_hz=float(hz) if isinstance(hz, int | float) and hz > 0 else DEFAULT_CONTROL_HZ,
            max_steps=_opt_int(known.get("max_steps")) or 0,
            image_size=(int(size[0]), int(size[1])) if isinstance(size, list | tuple) and len(size) == 2 else None,
            scenario=dict(scenario) if isinstance(scenario, Mapping) else {}, extra=extra,
        )  # fmt: skip


@dataclass(frozen=True)
class Outcome:
    """How an episode ended, as judged against the scenario.

    Attributes:
        success: the target is in the bin and nothing else is; for a scenario without a target: the
            policy abstained and nothing went into the bin.
        abstained: the policy declined the task.
        steps: control steps the controller acted for.
        reason: the judge's verdict, prefixed by the policy's own reason when it gave one.
        ended_by: what ended it ("policy done", "cut at limit", "ended by operator", "error", ...).
        cut_at_limit: the step limit ended it before the controller was done.
        policy_reason: the policy's own reason (abstention, planner failure), "" when none.
        recovered: the file was recovered after a crash (its outcome is unknown).
    """

    success: bool = False
    abstained: bool = False
    steps: int = 0
    target: str | None = None
    reason: str = ""
    in_bin: tuple[str, ...] = ()
    ended_by: str = ""
    controller: str = ""
    cut_at_limit: bool = False
    policy_reason: str = ""
    recovered: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def verdict(self) -> str:
        """"success" / "failure", with the reason: the one-line summary displays show."""
        return ("success" if self.success else "failure") + (f" ({self.reason})" if self.reason else "")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        extra = d.pop("extra")
        d["in_bin"] = list(self.in_bin)
        return {**extra, **d}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> Outcome:
        known, extra = _known(cls, dict(d or {}))
        in_bin = known.get("in_bin") or ()
        target = known.get("target")
        return cls(
            success=bool(known.get("success", False)), abstained=bool(known.get("abstained", False)),
            steps=_opt_int(known.get("steps")) or 0, target=str(target) if target is not None else None,
            reason=str(known.get("reason") or ""), in_bin=tuple(str(n) for n in in_bin),
            ended_by=str(known.get("ended_by") or ""), controller=str(known.get("controller") or ""),
            cut_at_limit=bool(known.get("cut_at_limit", False)), policy_reason=str(known.get("policy_reason") or ""),
            recovered=bool(known.get("recovered", False)), extra=extra,
        )  # fmt: skip
