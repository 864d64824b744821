"""One episode interface for recordings the project did not make (LeRobot datasets, other tools' MCAPs).

An episode source answers what the project's consumers ask an `EpisodeReader`: `len()`, `meta`,
`outcome`, `status`, `stamps`, `duration_s`, `frame(i, include=...)` as an `EpisodeFrame` whose views
are `RecordedView`s, `iter_frames()`, `joint_series()` and `action_series()`, `close()` and use as a
context manager. So the rollout browser, the grounding batch and the exporters take a dataset episode
the way they take a recorded one. `meta` is a plain dict with the catalog's keys: name, frames,
duration_s, instruction (= the episode's task), policy ("dataset"), source (the file or folder).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Collection, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np

from obeyed_core.record.reader import GLOBAL_FIELDS, VIEW_LAYERS, EpisodeFrame
from obeyed_core.types import View

#: What a dataset episode's outcome says: datasets record no success / failure.
DATASET_OUTCOME: dict[str, Any] = {"success": None, "abstained": False, "reason": "not recorded in the dataset",
                                   "ended_by": "dataset"}


class DatasetError(ValueError):
    """Input a user can fix (bad version, missing file, unknown key): the message says how."""


def check_include(include: Collection[str] | None) -> set[str]:
    want = set(VIEW_LAYERS + GLOBAL_FIELDS) if include is None else set(include)
    unknown = want - set(VIEW_LAYERS + GLOBAL_FIELDS)
    if unknown:
        raise ValueError(f"unknown layers {sorted(unknown)}; choose from {VIEW_LAYERS + GLOBAL_FIELDS}")
    return want


class EpisodeSource(ABC):
    """Base of every non-MCAP-recording episode: subclasses set the arrays and implement `_frame`."""

    path: Path
    status: str = "ok"
    problems: list[str]

    def __init__(self, path: Path, meta: dict[str, Any], stamps: np.ndarray, state: np.ndarray | None,
                 action: np.ndarray | None, joint_names: list[str]) -> None:
        self.path = Path(path)
        self.stamps = np.asarray(stamps, np.float64)
        self._state = state
        self._action = action
        self.joint_names = list(joint_names)
        self.problems = []
        self.meta: dict[str, Any] = {**meta, "frames": len(self.stamps), "duration_s": self.duration_s,
                                     "policy": "dataset"}
        self.outcome: dict[str, Any] | None = dict(DATASET_OUTCOME)

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def duration_s(self) -> float:
        return float(self.stamps[-1] - self.stamps[0]) if len(self.stamps) > 1 else 0.0

    def _check(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"step {i} out of range (episode has {n} steps)")
        return i % n

    def joint_series(self, *, decode: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(t [N] seconds, state [N x D]) for plotting."""
        if self._state is None:
            return self.stamps, np.zeros((len(self), 0))
        return self.stamps, self._state.astype(np.float64)

    def action_series(self, *, decode: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(t [N] seconds, action [N x D])."""
        if self._action is None:
            return self.stamps[:0], np.zeros((0, 0))
        return self.stamps, self._action.astype(np.float64)

    def frame(self, i: int, *, include: Collection[str] | None = None) -> EpisodeFrame:
        i = self._check(i)
        want = check_include(include)
        fr = self._frame(i, want)
        if "joint_states" in want and self._state is not None:
            fr.joint_names, fr.q = list(self.joint_names), self._state[i].astype(np.float64)
        if "action" in want and self._action is not None:
            fr.action = self._action[i].astype(np.float64)
        if "instruction" in want:
            fr.instruction = str(self.meta.get("instruction", ""))
        return fr

    @abstractmethod
    def _frame(self, i: int, want: set[str]) -> EpisodeFrame:
        """The images of step `i` for the layers in `want` (each source reads its own storage)."""

    def iter_frames(self, *, include: Collection[str] | None = None) -> Iterator[EpisodeFrame]:
        for i in range(len(self)):
            yield self.frame(i, include=include)

    @abstractmethod
    def view_size(self, view: View) -> tuple[int, int] | None:
        """(height, width) of a view's colour images, None when the view is not mapped."""

    def close(self) -> None:  # noqa: B027 - sources that hold files override it; the rest hold nothing
        """Release what the source holds open."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
