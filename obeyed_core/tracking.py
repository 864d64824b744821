"""Mask tracking and the re-grounding gate (paper section IV: the VLM grounds once, then masks are tracked).

Association is Hungarian matching on mask IoU (`scipy.optimize.linear_sum_assignment`), not supervision's
ByteTrack: ByteTrack matches Kalman-predicted *boxes*, and on a cluttered table the boxes of neighbouring
objects overlap heavily and the arm's box covers half the image, while masks barely overlap. Its two
strengths are kept in simpler form: a constant-velocity prediction (the previous mask is shifted by the
track's image velocity, so a grasped object that moves keeps its track while its IoU with the predicted
mask stays above `iou_threshold`, 0.2 by default) and lost tracks that stay alive for `max_missing` cycles.

Arm handling: every `robot_arm` proposal belongs to the one robot track (there is one robot, and its mask
changes too fast for IoU matching to mean anything); a track that goes missing while its last mask is
mostly covered by the arm is marked occluded, lives longer (`max_occluded`) and does not count as
disappeared for the gate. A proposal that is mostly inside the previous mask of a track that was matched
this cycle is a fragment of that object (the arm cutting it in two) and gets the same track id.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from obeyed_core.types import ProposalClass, Proposals, Selection


@dataclass
class Track:
    """One tracked object (or the robot) in one view."""

    id: int
    cls: ProposalClass
    label: str | None
    mask: np.ndarray  # H x W bool, last seen (union of the proposals assigned to it)
    centroid: np.ndarray  # (x, y) pixels, last seen
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  # pixels per cycle
    hits: int = 0  # cycles seen in total
    streak: int = 0  # consecutive cycles seen, up to now
    missing: int = 0  # consecutive cycles not seen
    occluded: bool = False  # missing, and its last mask is mostly under the robot arm now
    age: int = 0  # cycles since the track was born
    small: np.ndarray | None = field(default=None, repr=False)  # mask subsampled for IoU, cached


def _shift(mask: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """Zero-filled translation of a mask by (dx, dy) pixels."""
    if dx == 0 and dy == 0:
        return mask
    h, w = mask.shape
    out = np.zeros_like(mask)
    if abs(dx) >= w or abs(dy) >= h:
        return out
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[yd, xd] = mask[ys, xs]
    return out


def _flat(masks: np.ndarray, stride: int) -> np.ndarray:
    """N x (h*w) float32 of masks subsampled by `stride`: IoU for association does not need every pixel."""
    sub = masks[:, ::stride, ::stride]
    return sub.reshape(len(masks), -1).astype(np.float32)


def _centre_grid(h: int, w: int, stride: int) -> np.ndarray:
    """(h/stride * w/stride) x 2 float32 pixel coordinates (x, y) of the subsampled grid."""
    ys, xs = np.mgrid[0:h:stride, 0:w:stride]
    return np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float32)


def _intersections(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|A_i ∩ B_j| for flattened 0/1 float masks, one BLAS product."""
    return a @ b.T


@dataclass
class MaskTracker:
    """Keeps track ids across cycles for the proposals of one view.

    Args:
        iou_threshold: lowest IoU (with the motion-predicted previous mask) that continues a track.
        max_missing: cycles a lost track waits to be re-found before it dies.
        max_occluded: the same for a track hidden behind the robot arm.
        fragment_overlap: share of a leftover proposal inside a matched track's previous mask that makes it
            a fragment of that track.
        occlusion_overlap: share of a lost track's last mask under the current arm mask that makes it occluded.
        jump_radii: furthest a track seen last cycle may jump (centre distance, in its own radii) and still
            continue with a leftover proposal of similar size (second association pass).
        jump_area_ratio: largest area ratio (either way) between that proposal and the track.
        stride: pixel subsampling for IoU computation.
    """

    iou_threshold: float = 0.2
    max_missing: int = 30
    max_occluded: int = 300
    fragment_overlap: float = 0.6
    occlusion_overlap: float = 0.5
    jump_radii: float = 2.0
    jump_area_ratio: float = 2.0
    stride: int = 2
    tracks: dict[int, Track] = field(default_factory=dict)
    cycle: int = 0
    _next_id: int = 1

    def reset(self) -> None:
        self.tracks.clear()
        self.cycle = 0
        self._next_id = 1

    def _new_track(
        self, cls: ProposalClass, label: str | None, mask: np.ndarray, centroid: np.ndarray
    ) -> int:
        tid = self._next_id
        self._next_id += 1
        self.tracks[tid] = Track(tid, cls, label, mask, centroid)
        return tid

    def update(self, proposals: Proposals) -> list[int]:
        """Assign a track id to every proposal (index i -> id); fragments of one object share its id.

        The robot is matched first (all its proposals are one track), then objects by mask IoU, then by
        jumps and fragments; whatever is left starts a new track. `_advance` then moves every track on.
        """
        self.cycle += 1
        n = len(proposals)
        ids: list[int | None] = [None] * n
        P, p_area, p_cent = self._proposal_stats(proposals)
        robot_idx = [i for i in range(n) if proposals.classes[i] == "robot_arm"]
        obj_idx = [i for i in range(n) if proposals.classes[i] != "robot_arm"]
        robot_now = proposals.robot_mask() if n else np.zeros(proposals.masks.shape[1:], bool)
        robot_tid = self._assign_robot(robot_idx, robot_now, p_cent, ids)
        matched_tracks = self._match_objects(obj_idx, P, p_area, p_cent, ids)
        for i in obj_idx:
            if ids[i] is None:
                tid = self._new_track(
                    proposals.classes[i], proposals.labels[i], proposals.masks[i], p_cent[i]
                )
                ids[i] = tid
                matched_tracks[tid] = [i]
        if robot_idx and robot_tid is not None:
            matched_tracks[robot_tid] = robot_idx

        self._advance(proposals, matched_tracks, p_area, p_cent, robot_now)
        out = [int(t) for t in ids if t is not None]
        assert len(out) == n, "every proposal gets a track id"
        return out

    def _proposal_stats(self, proposals: Proposals) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(flattened subsampled masks, their areas, their centroids in pixels), computed once per cycle:
        every matching pass below reads them."""
        h, w = proposals.masks.shape[1:]
        grid = _centre_grid(h, w, self.stride)
        n = len(proposals)
        P = _flat(proposals.masks, self.stride) if n else np.zeros((0, grid.shape[0]), np.float32)
        p_area = P.sum(axis=1)
        p_cent = (P @ grid) / np.maximum(p_area, 1.0)[:, None]
        return P, p_area, p_cent

    def _assign_robot(self, robot_idx: list[int], robot_now: np.ndarray, p_cent: np.ndarray,
                      ids: list[int | None]) -> int | None:
        """The robot: one track for all arm proposals (there is one robot, and its mask changes too fast for
        IoU to follow). Returns that track's id, born here if the arm is seen for the first time."""
        robot_tid = next((t.id for t in self.tracks.values() if t.cls == "robot_arm"), None)
        if robot_idx:
            if robot_tid is None:
                robot_tid = self._new_track("robot_arm", "robot_arm", robot_now, p_cent[robot_idx[0]])
            for i in robot_idx:
                ids[i] = robot_tid
        return robot_tid

    def _predicted_masks(self, obj_tracks: list[Track]) -> np.ndarray:
        """Each track's previous mask (subsampled, cached on the track) shifted by its velocity, flattened:
        the constant-velocity prediction that lets a moving object keep its IoU."""
        s = self.stride
        predicted = []
        for t in obj_tracks:
            small = t.mask[::s, ::s] if t.small is None else t.small
            t.small = small
            predicted.append(_shift(small, *np.round(t.velocity / s).astype(int)))
        return np.stack(predicted).reshape(len(obj_tracks), -1).astype(np.float32)

    def _match_objects(self, obj_idx: list[int], P: np.ndarray, p_area: np.ndarray, p_cent: np.ndarray,
                       ids: list[int | None]) -> dict[int, list[int]]:
        """Objects: Hungarian on IoU with each track's motion-predicted previous mask, then the jump and
        fragment passes for the leftovers. Fills `ids`; returns track id -> the proposals it took."""
        obj_tracks = [t for t in self.tracks.values() if t.cls != "robot_arm"]
        matched_tracks: dict[int, list[int]] = {}
        if not (obj_idx and obj_tracks):
            return matched_tracks
        T = self._predicted_masks(obj_tracks)
        t_area = T.sum(axis=1)
        inter = _intersections(P[obj_idx], T)
        union = p_area[obj_idx][:, None] + t_area[None, :] - inter
        iou = np.where(union > 0, inter / np.maximum(union, 1.0), 0.0)
        rows, cols = linear_sum_assignment(-iou)
        for r, c in zip(rows, cols, strict=True):
            if iou[r, c] >= self.iou_threshold:
                ids[obj_idx[r]] = obj_tracks[c].id
                matched_tracks.setdefault(obj_tracks[c].id, []).append(obj_idx[r])
        # A leftover that can continue its own track is not a fragment of a neighbour (an object dropped
        # onto the bin lands on pixels the bin had a cycle ago): the jump pass comes first.
        self._match_jumps(obj_idx, obj_tracks, ids, matched_tracks, p_area, p_cent, t_area)
        self._match_fragments(obj_idx, obj_tracks, ids, matched_tracks, p_area, inter)
        return matched_tracks

    def _match_fragments(self, obj_idx: list[int], obj_tracks: list[Track], ids: list[int | None],
                         matched: dict[int, list[int]], p_area: np.ndarray, inter: np.ndarray) -> None:
        """Leftovers mostly inside a matched track's predicted mask are fragments of it (the arm cutting an
        object in two): they take that track's id, the one holding the largest share of their pixels."""
        col_of = {t.id: j for j, t in enumerate(obj_tracks)}
        for r, i in enumerate(obj_idx):
            if ids[i] is not None or p_area[i] == 0:
                continue
            cands = [(inter[r, col_of[tid]] / p_area[i], tid) for tid in matched]
            if cands:
                share, tid = max(cands)
                if share >= self.fragment_overlap:
                    ids[i] = tid
                    matched[tid].append(i)

    def separate(self, track_ids: Sequence[int], proposals: Proposals, groups: Sequence[Sequence[int]]) -> list[int]:
        """Proposals the grounder gave to different names cannot be one object: the track ids, corrected.

        `groups` are 0-based proposal indices per name. Where a later group shares a track with an earlier
        one (fragment matching merged, say, a released object with the bin it fell onto), its proposals move
        to a new track of their own and their pixels leave the old track's mask.
        """
        ids = [int(t) for t in track_ids]
        owner: dict[int, int] = {}
        for g, idx in enumerate(groups):
            clash = sorted({ids[i] for i in idx if owner.get(ids[i], g) != g})
            for tid in clash:
                moved = [i for i in idx if ids[i] == tid]
                mask = np.any(proposals.masks[moved], axis=0)
                ys, xs = np.nonzero(mask)
                new = self._new_track(proposals.classes[moved[0]], proposals.labels[moved[0]], mask,
                                      np.array([xs.mean(), ys.mean()]) if len(xs) else np.zeros(2))
                self.tracks[new].hits = self.tracks[new].streak = 1
                old = self.tracks.get(tid)
                if old is not None:
                    old.mask, old.small = old.mask & ~mask, None
                for i in moved:
                    ids[i] = new
                owner[new] = g
            for i in idx:
                owner.setdefault(ids[i], g)
        return ids

    def _match_jumps(self, obj_idx: list[int], obj_tracks: list[Track], ids: list[int | None],
                     matched: dict[int, list[int]], p_area: np.ndarray, p_cent: np.ndarray,
                     t_area: np.ndarray) -> None:
        """Second pass: a track seen last cycle and a leftover proposal of a similar size near its predicted
        centre are one object that moved further than its own size allows IoU to follow (a small object
        dropped into the bin, or a newly born track with no velocity yet). Hungarian on centre distance in
        track radii; at most `jump_radii` radii, area ratio at most `jump_area_ratio`."""
        rows = [r for r, i in enumerate(obj_idx) if ids[i] is None and p_area[i] > 0]
        cols = [c for c, t in enumerate(obj_tracks) if t.id not in matched and t.missing == 0 and t_area[c] > 0]
        if not rows or not cols:
            return
        s2 = float(self.stride**2)
        radius = np.sqrt(t_area[cols] * s2 / np.pi)
        pred = np.stack([obj_tracks[c].centroid + obj_tracks[c].velocity for c in cols])
        cent = p_cent[[obj_idx[r] for r in rows]]
        dist = np.linalg.norm(cent[:, None, :] - pred[None, :, :], axis=2) / radius[None, :]
        ratio = p_area[[obj_idx[r] for r in rows]][:, None] / t_area[cols][None, :]
        ok = (dist <= self.jump_radii) & (ratio <= self.jump_area_ratio) & (ratio >= 1 / self.jump_area_ratio)
        cost = np.where(ok, dist, 1e6)
        for r, c in zip(*linear_sum_assignment(cost), strict=True):
            if ok[r, c]:
                i, tid = obj_idx[rows[r]], obj_tracks[cols[c]].id
                ids[i] = tid
                matched[tid] = [i]

    def _advance(
        self,
        proposals: Proposals,
        matched: dict[int, list[int]],
        p_area: np.ndarray,
        p_cent: np.ndarray,
        robot_now: np.ndarray,
    ) -> None:
        """Update seen tracks from their proposals, age the unseen ones, drop the dead."""
        for tid, t in list(self.tracks.items()):
            t.age += 1
            idx = matched.get(tid)
            if idx:
                mask = proposals.masks[idx[0]] if len(idx) == 1 else np.any(proposals.masks[idx], axis=0)
                area = p_area[idx].sum()
                cent = (p_cent[idx] * p_area[idx][:, None]).sum(axis=0) / max(float(area), 1.0)
                if t.hits > 0 and t.missing == 0 and t.cls != "robot_arm":
                    t.velocity = 0.5 * t.velocity + 0.5 * (cent - t.centroid)
                else:
                    t.velocity = np.zeros(2)
                t.mask, t.centroid, t.small = mask, cent, None
                if proposals.labels[idx[0]] is not None:
                    t.label = proposals.labels[idx[0]]
                t.hits += 1
                t.streak += 1
                t.missing = 0
                t.occluded = False
                continue
            t.missing += 1
            t.streak = 0
            t.velocity = np.zeros(2)
            area = int(t.mask.sum())
            covered = int(np.count_nonzero(t.mask & robot_now))
            t.occluded = t.cls != "robot_arm" and area > 0 and covered >= self.occlusion_overlap * area
            limit = self.max_occluded if t.occluded else self.max_missing
            if t.missing > limit:
                del self.tracks[tid]


@dataclass
class SelectionTracker:
    """Carries the VLM's selection (name -> marks, fixed at grounding time) to later cycles via track ids."""

    track_ids: dict[str, set[int]] = field(default_factory=dict)
    grounded: Selection | None = None

    def start(
        self, selection: Selection, track_ids: Sequence[int], proposals: Proposals | None = None
    ) -> None:
        """Remember which tracks each name was grounded to; robot_arm marks are dropped (never a task object)."""
        self.grounded = selection
        self.track_ids = {}
        for name, marks in selection.marks.items():
            keep = set()
            for m in marks:
                if not 1 <= m <= len(track_ids):
                    continue
                if proposals is not None and proposals.classes[m - 1] == "robot_arm":
                    continue
                keep.add(int(track_ids[m - 1]))
            self.track_ids[name] = keep

    @property
    def selected_tracks(self) -> set[int]:
        return set().union(*self.track_ids.values()) if self.track_ids else set()

    def carry(self, track_ids: Sequence[int]) -> Selection:
        """The selection in terms of the current proposals (marks 1-based), with source "tracked"."""
        if self.grounded is None:
            raise RuntimeError("SelectionTracker.carry called before start()")
        marks = {
            name: [i + 1 for i, tid in enumerate(track_ids) if tid in tids]
            for name, tids in self.track_ids.items()
        }
        return Selection(marks, "tracked", dict(self.grounded.confidence), self.grounded.raw)


@dataclass
class RegroundGate:
    """Decides when to re-run VLM grounding: a new object track persists, or a selected task object vanishes.

    `confirm` consecutive cycles are needed either way, so a one-frame flicker does not fire, except while
    a task name is still unfound in the view (`searching`): then a new object may be the one looked for
    (the target entering the wrist camera) and fires on its first cycle. Each event fires once; `reset()`
    after a re-grounding takes the tracks of that moment as known.
    """

    confirm: int = 2
    known: set[int] = field(default_factory=set)
    selected: set[int] = field(default_factory=set)
    searching: bool = False
    _reported_missing: set[int] = field(default_factory=set)

    def reset(self, tracker: MaskTracker, selected: set[int], *, searching: bool = False) -> None:
        self.known = set(tracker.tracks)
        self.selected = set(selected)
        self.searching = searching
        self._reported_missing = set()

    def check(self, tracker: MaskTracker) -> tuple[bool, str]:
        """(fire, reason) for the tracker's state after this cycle's update."""
        reasons: list[str] = []
        for tid, t in sorted(tracker.tracks.items()):
            if t.cls == "robot_arm" or tid in self.known:
                continue
            if t.streak >= (1 if self.searching else self.confirm):
                self.known.add(tid)
                reasons.append(f"new object track {tid}" + (f" ({t.label})" if t.label else ""))
        for tid in sorted(self.selected):
            seen = tracker.tracks.get(tid)
            if seen is not None and seen.missing == 0:
                self._reported_missing.discard(tid)
                continue
            if tid in self._reported_missing:
                continue
            if seen is None:
                self._reported_missing.add(tid)
                reasons.append(f"task object track {tid} lost")
            elif seen.missing >= self.confirm and not seen.occluded:
                self._reported_missing.add(tid)
                label = f" ({seen.label})" if seen.label else ""
                reasons.append(f"task object track {tid}{label} missing for {seen.missing} cycles")
        return bool(reasons), "; ".join(reasons)
