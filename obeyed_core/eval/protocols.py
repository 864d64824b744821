"""The paper's evaluation grid: which scenarios, which policies and grounding modes, and the seed of each trial.

A *cell* is one row of a results table: a scenario family (`ScenarioSpec`), the policy that acts, the
segmenter and the grounding mode. Each cell runs `episodes` trials; trial i of a cell is fully determined
by (spec, i, base seed), so the same command always runs the same scenes.

Seed scheme (recorded per episode in results.json):
  * distractors / unseen / background / spatial (any word): trial i uses seed `base_seed + i`, exactly the
    seeds `obeyed sim demo --scenario P --k K --seed base_seed --episodes N` runs, so a cell can be checked
    by hand;
  * absent, per named object: trial i uses the i-th seed >= `base_seed` (in increasing order) whose sampled
    "absent" scenario names that object (the object on the table is whatever that seed places);
  * spatial, per word: the i-th seed >= `base_seed` whose sampled "spatial" scenario asks for that word.
Seeds do not depend on the policy, segmenter or mode, so every policy and ablation sees the same scenes.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from typing import Any, Literal

from obeyed_core.sim.objects import BACKGROUNDS, SEEN_NAMES
from obeyed_core.sim.scenarios import DISTRACTOR_COUNTS, SPATIAL_WORDS, Scenario, sample_scenario

#: The grounding ablation rows of the paper (full; single-stage + depth; two-stage RGB-only;
#: single-stage RGB-only; no grounding).
ABLATION_MODES: tuple[str, ...] = ("full", "single-stage", "rgb-only", "single-stage-rgb", "none")
#: Protocol groups `--protocols` selects from.
GROUPS: tuple[str, ...] = ("distractors", "absent", "spatial", "unseen", "background", "ablation", "grounding",
                           "runtime")
SHIFTED_BACKGROUNDS: tuple[str, ...] = tuple(b for b in BACKGROUNDS if b != "none")
#: Unseen protocol: one unseen target and four unseen distractors, as in the paper.
UNSEEN_K = 4
#: Seeds searched past `base_seed` for a filtered cell before giving up (a filter matches 1 in 3..8 seeds).
MAX_SEED_SEARCH = 100_000

CellKind = Literal["policy", "grounding"]


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario family: a protocol, optionally narrowed to one k, background, absent object or word."""

    protocol: str
    k: int | None = None
    background: str | None = None
    absent_object: str | None = None
    spatial: str | None = None

    @property
    def key(self) -> str:
        p = self.protocol
        if p in ("distractors", "unseen"):
            return f"{p}-k{self.k}"
        if p == "background":
            return f"background-{self.background}"
        if p == "absent":
            return f"absent-{self.absent_object}" if self.absent_object else "absent"
        return f"spatial-{self.spatial}" if self.spatial else "spatial"

    def seed(self, episode: int, base_seed: int) -> int:
        """The seed of trial `episode` (see the module docstring for the scheme)."""
        if episode < 0:
            raise ValueError(f"episode index must be >= 0, got {episode}")
        if self.absent_object is None and self.spatial is None:
            return base_seed + episode
        return _filtered_seeds(self.protocol, self.absent_object or self.spatial or "", base_seed, episode + 1)[
            episode]

    def scenario(self, episode: int, base_seed: int) -> Scenario:
        return self.scenario_for_seed(self.seed(episode, base_seed))

    def scenario_for_seed(self, seed: int) -> Scenario:
        return sample_scenario(self.protocol, k=self.k, background=self.background, seed=seed)


#: (protocol, wanted, base seed) -> [matching seeds found so far, next seed to try]
_FOUND: dict[tuple[str, str, int], tuple[list[int], list[int]]] = {}
#: (protocol, seed) -> what that seed's scenario queries (shared by the cells of one protocol)
_QUERIED: dict[tuple[str, int], str] = {}


def _filtered_seeds(protocol: str, wanted: str, base_seed: int, n: int) -> list[int]:
    """The first `n` seeds >= base_seed whose sampled scenario queries `wanted` (searched once, extended)."""
    found, nxt = _FOUND.setdefault((protocol, wanted, base_seed), ([], [base_seed]))
    while len(found) < n:
        if nxt[0] >= base_seed + MAX_SEED_SEARCH:
            raise ValueError(f"{protocol} {wanted!r}: only {len(found)} of {n} seeds in {MAX_SEED_SEARCH} tries")
        key = (protocol, nxt[0])
        if key not in _QUERIED:
            _QUERIED[key] = sample_scenario(protocol, seed=nxt[0]).queried
        if _QUERIED[key] == wanted:
            found.append(nxt[0])
        nxt[0] += 1
    return found


@dataclass(frozen=True)
class Cell:
    """One results row: `kind` "policy" (the policy acts, success is the sim's judgement) or "grounding"
    (the scripted expert acts while a grounder in `mode` watches; success is grounding correctness)."""

    kind: CellKind
    scenario: ScenarioSpec
    policy: str
    segmenter: str
    mode: str
    vlm: str

    @property
    def slug(self) -> str:
        """A file-name-safe id, unique per cell."""
        raw = f"{self.kind}_{_safe(self.policy)}_{_safe(self.segmenter)}_{self.mode}_{self.scenario.key}"
        return "".join(c if c.isalnum() or c in "-_." else "_" for c in raw)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["scenario_key"] = self.scenario.key
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Cell:
        return cls(d["kind"], ScenarioSpec(**d["scenario"]), d["policy"], d["segmenter"], d["mode"], d["vlm"])


def _safe(text: str) -> str:
    return text.replace(":", "-").replace("/", "-").replace("#", "-")


def config_hash(cell: Cell, *, episode: int, seed: int, settings: dict[str, Any]) -> str:
    """What a stored episode result must match to be reused (cell, trial, seed, size, step bound, ...)."""
    blob = json.dumps({"cell": cell.to_dict(), "episode": episode, "seed": seed, "settings": settings},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def main_specs(group: str) -> list[ScenarioSpec]:
    """The scenario families of one protocol group of the paper's main results."""
    if group == "distractors":
        return [ScenarioSpec("distractors", k=k) for k in DISTRACTOR_COUNTS]
    if group == "absent":
        return [ScenarioSpec("absent", absent_object=name) for name in SEEN_NAMES]
    if group == "spatial":
        return [ScenarioSpec("spatial", spatial=w) for w in SPATIAL_WORDS]
    if group == "unseen":
        return [ScenarioSpec("unseen", k=UNSEEN_K)]
    if group == "background":
        return [ScenarioSpec("background", background=b) for b in SHIFTED_BACKGROUNDS]
    raise ValueError(f"unknown protocol group {group!r}; known: {', '.join(GROUPS)}")


#: The three columns of the paper's ablation table: 4 seen distractors, spatial reasoning, 4 unseen.
ABLATION_SPECS: tuple[ScenarioSpec, ...] = (ScenarioSpec("distractors", k=4), ScenarioSpec("spatial"),
                                            ScenarioSpec("unseen", k=UNSEEN_K))
RUNTIME_SPEC = ScenarioSpec("distractors", k=4)


def parse_groups(text: str | None) -> tuple[str, ...]:
    if not text or text == "all":
        return GROUPS
    groups = tuple(g.strip() for g in text.split(",") if g.strip())
    bad = [g for g in groups if g not in GROUPS]
    if bad:
        raise ValueError(f"unknown protocol group(s) {', '.join(bad)}; choose from {', '.join(GROUPS)} or all")
    return groups


def build_cells(*, policies: list[str], segmenters: list[str], vlm: str, groups: tuple[str, ...]) -> list[Cell]:
    """Every cell of the grid, deduplicated, in a stable order.

    Main protocols: each policy x segmenter in mode "full". Ablation: each grounded policy (not the expert)
    in every mode on the ablation columns. Grounding: the expert acts and a grounder in each mode watches
    (grounding metrics isolated from the policy). Runtime: each grounded policy with no grounding ("none"),
    the paper's raw-policy baseline for rollout time.
    """
    cells: list[Cell] = []
    grounded = [p for p in policies if p != "expert"]
    for seg in segmenters:
        for g in groups:
            if g in ("distractors", "absent", "spatial", "unseen", "background"):
                cells += [Cell("policy", s, p, seg, "full", vlm) for p in policies for s in main_specs(g)]
            elif g == "ablation":
                cells += [Cell("policy", s, p, seg, m, vlm) for p in grounded for m in ABLATION_MODES
                          for s in ABLATION_SPECS]
            elif g == "grounding":
                cells += [Cell("grounding", s, "expert", seg, m, vlm) for m in ABLATION_MODES for s in ABLATION_SPECS]
            elif g == "runtime":
                cells += [Cell("policy", RUNTIME_SPEC, p, seg, "none", vlm) for p in grounded]
    return list(dict.fromkeys(cells))  # each cell once, in first-listed order
