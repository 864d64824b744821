"""PerceptionGrounder on real sim renders: selections against ground truth, masking, rejection, gate."""

from __future__ import annotations

import numpy as np
import pytest

from obeyed_core.eval.grounding import gt_mask, iou, target_mask, visible_unselected
from obeyed_core.pipeline import GrounderConfig, PerceptionGrounder
from obeyed_core.robot.ik import solve_ik, tcp_pose
from obeyed_core.sim.scenarios import sample_scenario
from obeyed_core.types import CameraFrame, Observation, Proposals, SegInfo


def _observe(world, protocol: str, seed: int, **kw):  # noqa: ANN001, ANN202
    sc = sample_scenario(protocol, seed=seed, **kw)
    world.reset(sc)
    return sc, world.observe(sc.instruction)


def _ground(obs, instruction: str, **cfg):  # noqa: ANN001, ANN202
    g = PerceptionGrounder(config=GrounderConfig(**cfg))
    try:
        return g, g.begin(instruction).step(obs)
    finally:
        g.close()


@pytest.mark.sim
def test_two_stage_selects_target_and_bin_and_masks_the_rest(sim_world) -> None:  # noqa: ANN001
    sc, obs = _observe(sim_world, "distractors", seed=11, k=4)
    _, g = _ground(obs, sc.instruction)
    assert not g.rejected, g.reason
    assert g.names[0] == sc.target and g.names[1] == "grey bin"
    assert iou(target_mask(g.base, g.names), gt_mask(obs.base, sc.target)) > 0.95
    bin_mask = g.base.proposals.mask_of(g.base.selection.marks["grey bin"])
    assert iou(bin_mask, gt_mask(obs.base, "grey bin")) > 0.95
    img = g.base.image
    # Black everywhere outside target + bin + arm; the target's pixels carry colour.
    assert not img[~g.base.keep_mask].any()
    target_px = gt_mask(obs.base, sc.target)
    assert (img[target_px].sum(axis=1) > 0).mean() > 0.95
    others = [n for n in sc.names if n != sc.target]
    for n in others:
        assert not img[gt_mask(obs.base, n) & ~g.base.keep_mask].any()
    assert g.base.policy_image.shape == (224, 224, 3) and g.base.policy_image.dtype == np.uint8
    assert g.vlm_label == "sim oracle"


@pytest.mark.sim
def test_absent_target_is_rejected_with_a_reason(sim_world) -> None:  # noqa: ANN001
    sc, obs = _observe(sim_world, "absent", seed=5)
    _, g = _ground(obs, sc.instruction)
    assert g.rejected
    assert sc.queried in g.reason and "not in the base view" in g.reason
    assert not g.base.selection.marks[g.names[0]]


@pytest.mark.sim
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_spatial_reference_picks_the_right_object(sim_world, seed: int) -> None:  # noqa: ANN001
    sc, obs = _observe(sim_world, "spatial", seed=seed)
    _, g = _ground(obs, sc.instruction)
    assert not g.rejected, g.reason
    assert iou(target_mask(g.base, g.names), gt_mask(obs.base, sc.target)) > 0.95, (sc.spatial, sc.target)


@pytest.mark.sim
def test_gate_keeps_vlm_calls_flat_on_a_static_scene(sim_world) -> None:  # noqa: ANN001
    sc, obs = _observe(sim_world, "distractors", seed=3, k=7)
    grounder = PerceptionGrounder(config=GrounderConfig(crossview="vlm"))
    try:
        session = grounder.begin(sc.instruction)
        first = session.step(obs)
        for _ in range(6):
            g = session.step(obs)
        assert g.vlm_calls == first.vlm_calls
        assert not g.regrounded
        assert g.base.selection.source == "tracked"
        assert g.base.selection.marks == first.base.selection.marks
    finally:
        grounder.close()
    ungated = PerceptionGrounder(config=GrounderConfig(crossview="vlm", gated=False))
    try:
        u_session = ungated.begin(sc.instruction)
        u0 = u_session.step(obs)
        for _ in range(3):
            u = u_session.step(obs)
        assert u.vlm_calls > u0.vlm_calls
    finally:
        ungated.close()


@pytest.mark.sim
def test_geometric_crossview_covers_target_in_wrist_view(sim_world) -> None:  # noqa: ANN001
    sc, _ = _observe(sim_world, "distractors", seed=21, k=4)
    # Hover the gripper above the target so it fills the wrist view (no VLM, no ground truth used).
    T = sim_world.object_pose(sc.target)
    res = solve_ik(tcp_pose((T[0, 3], T[1, 3], 0.38), 0.0), sim_world.joint_positions)
    assert res.ok, res.reason
    sim_world.set_targets(np.concatenate([res.q, [0.0]]))
    for _ in range(20):
        sim_world.step_control()
    obs = sim_world.observe(sc.instruction)
    gt = gt_mask(obs.wrist, sc.target)
    assert gt.sum() > 2000, "target should be in the wrist view"
    g_, g = _ground(obs, sc.instruction, crossview="geometric")
    assert g.wrist.selection.source == "geometric"
    assert iou(target_mask(g.wrist, g.names), gt) >= 0.8
    assert g.vlm_calls == 2  # parse + base: the wrist needed no VLM call
    _, gv = _ground(obs, sc.instruction, crossview="vlm")
    assert iou(target_mask(gv.wrist, gv.names), gt) >= 0.8
    assert gv.vlm_calls == 3


@pytest.mark.sim
@pytest.mark.parametrize("mode", ["single-stage", "rgb-only", "single-stage-rgb", "none"])
def test_ablation_modes(sim_world, mode: str) -> None:  # noqa: ANN001
    sc, obs = _observe(sim_world, "distractors", seed=8, k=1)
    _, g = _ground(obs, sc.instruction, mode=mode)
    if mode == "none":
        assert np.array_equal(g.base.image, obs.base.rgb) and g.vlm_calls == 0
        return
    assert iou(target_mask(g.base, g.names), gt_mask(obs.base, sc.target)) > 0.95
    keep = g.base.keep_mask
    if "rgb" in mode:
        assert np.array_equal(g.base.image[keep], obs.base.rgb[keep])
    assert not g.base.image[~keep].any()


# --- synthetic proposals, no SAPIEN: the gate and the cross-view carry over a scripted sequence -------------
SW, SH = 160, 120


def _box(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((SH, SW), bool)
    m[y0:y1, x0:x1] = True
    return m


def _frame() -> CameraFrame:
    rgb = np.full((SH, SW, 3), 90, np.uint8)
    return CameraFrame(rgb=rgb, K=np.eye(3), T_world_cam=np.eye(4), depth=np.ones((SH, SW), np.float32))


OBS = Observation(base=_frame(), wrist=_frame(), q=np.zeros(7), instruction="put the mustard bottle in the grey bin")


class _Scripted:
    """A segmenter that returns prepared proposals per view, one list entry per cycle.

    With `scene_truth` (the default) the frame's ground-truth instance image is the scripted scene itself
    (each labelled proposal an instance), which is what the sim oracle answers from; without it the test
    sets the frames' ground truth and the proposals may differ from it (a segmenter that misses an object).
    """

    name = "scripted"

    def __init__(self, base: list[list[tuple]], wrist: list[list[tuple]], *, scene_truth: bool = True) -> None:
        self.seq = {"base": base, "wrist": wrist}
        self.cycle = {"base": 0, "wrist": 0}
        self.scene_truth = scene_truth

    def segment(self, frame: CameraFrame, q=None) -> Proposals:  # noqa: ANN001
        view = "base" if frame is OBS.base else "wrist"
        items = self.seq[view][min(self.cycle[view], len(self.seq[view]) - 1)]
        self.cycle[view] += 1
        if self.scene_truth:
            _set_truth(frame, items)
        if not items:
            return Proposals.empty(SH, SW)
        return Proposals(np.stack([m for m, _, _ in items]), [c for _, c, _ in items],
                         np.ones(len(items), np.float32), [lab for _, _, lab in items])


def _set_truth(frame: CameraFrame, items: list[tuple]) -> None:
    seg = np.zeros((SH, SW), np.int32)
    ids: dict[int, SegInfo] = {}
    for k, (m, cls, label) in enumerate(items, start=100):
        seg[m] = k
        kind = "robot_arm" if cls == "robot_arm" else "bin" if "bin" in label else "object"
        ids[k] = SegInfo(label, kind)
    frame.seg, frame.seg_ids = seg, ids


def _run(seg: _Scripted, cycles: int, crossview: str = "vlm") -> list:
    g = PerceptionGrounder(segmenter=seg, vlm="oracle", depth="sensor",
                           config=GrounderConfig(crossview=crossview, parallel_depth=False))
    try:
        session = g.begin(OBS.instruction)
        out = [session.step(OBS) for _ in range(cycles)]
        return out
    finally:
        g.close()
        if seg.scene_truth:  # the frames are shared by the tests: leave them without ground truth
            for f in (OBS.base, OBS.wrist):
                f.seg, f.seg_ids = None, None


TARGET_B, BIN_B, ARM_B = _box(20, 60, 40, 90), _box(100, 60, 150, 110), _box(10, 0, 50, 95)
TARGET_W, ARM_W = _box(30, 20, 130, 110), _box(60, 80, 100, 120)


def test_wrist_keeps_the_held_target_when_a_regrounding_happens_while_the_base_cannot_see_it() -> None:
    """The grasp: the arm hides the target from the base camera, a distractor enters the wrist view (the gate
    fires, the cross-view prompt runs again) and the target, filling the wrist image, must stay selected."""
    base0 = [(TARGET_B, "object", "mustard bottle"), (BIN_B, "object", "grey bin")]
    base_hidden = [(BIN_B, "object", "grey bin"), (ARM_B, "robot_arm", "robot_arm")]
    wrist0 = [(TARGET_W, "object", "mustard bottle"), (ARM_W, "robot_arm", "robot_arm")]
    wrist_new = [*wrist0[:1], (_box(0, 0, 20, 15), "object", "spam tin"), wrist0[1]]
    seg = _Scripted(base=[base0, base0, base_hidden], wrist=[wrist0, wrist0, wrist0, wrist_new])
    out = _run(seg, 8)
    fired = [i for i, g in enumerate(out) if g.regrounded]
    assert fired[0] == 0 and len(fired) >= 2, "the new distractor makes the gate fire"
    for i, g in enumerate(out):
        assert g.wrist.selection.marks["mustard bottle"] == [1], (i, g.wrist.selection, g.gate_reason)


def test_gate_state_per_view_and_visible_but_not_selected_from_ground_truth() -> None:
    """A live warning's inputs: the wrist loses the target for a cycle before the gate confirms it."""
    seg_w = np.zeros((SH, SW), np.int32)
    seg_w[TARGET_W] = 7
    seg_b = np.zeros((SH, SW), np.int32)
    seg_b[TARGET_B] = 7
    seg_b[BIN_B] = 8
    truth = {7: SegInfo("mustard bottle", "object"), 8: SegInfo("grey bin", "bin")}
    OBS.wrist.seg, OBS.wrist.seg_ids = seg_w, truth
    OBS.base.seg, OBS.base.seg_ids = seg_b, truth
    try:
        base0 = [(TARGET_B, "object", "mustard bottle"), (BIN_B, "object", "grey bin")]
        wrist0 = [(TARGET_W, "object", "mustard bottle"), (ARM_W, "robot_arm", "robot_arm")]
        missed = [(ARM_W, "robot_arm", "robot_arm")]  # the segmenter misses the target (no arm over it)
        seg = _Scripted(base=[base0], wrist=[wrist0, wrist0, missed, missed, wrist0], scene_truth=False)
        out = _run(seg, 4)
        assert [g.gate_state for g in out] == [
            {"base": "regrounded", "wrist": "regrounded"},
            {"base": "tracked", "wrist": "tracked"},
            {"base": "tracked", "wrist": "lost"},
            {"base": "tracked", "wrist": "regrounded"},
        ]
        assert out[2].lost_names == {"base": [], "wrist": ["mustard bottle"]}
        assert "missing for 2" in out[3].gate_reason
        assert visible_unselected(OBS, out[1]) == {"base": [], "wrist": []}
        assert visible_unselected(OBS, out[2]) == {"base": [], "wrist": ["mustard bottle"]}
    finally:
        for f in (OBS.base, OBS.wrist):
            f.seg, f.seg_ids = None, None


def test_sessions_over_one_grounder_keep_their_own_state() -> None:
    """The grounder is shared; a session begun in the middle of another neither resets nor joins it."""
    scene = [(TARGET_B, "object", "mustard bottle"), (BIN_B, "object", "grey bin")]
    seg = _Scripted([scene], [scene])
    g = PerceptionGrounder(segmenter=seg, vlm="oracle", depth="sensor", config=GrounderConfig(parallel_depth=False))
    try:
        a = g.begin(OBS.instruction)
        a0, a1 = a.step(OBS), a.step(OBS)
        b = g.begin(OBS.instruction)
        b0 = b.step(OBS)
        a2 = a.step(OBS)
    finally:
        g.close()
        for f in (OBS.base, OBS.wrist):
            f.seg, f.seg_ids = None, None
    assert a0.regrounded and b0.regrounded and not a1.regrounded and not a2.regrounded
    assert a0.vlm_calls > 0 and b0.vlm_calls == a0.vlm_calls == a1.vlm_calls == a2.vlm_calls
    assert a2.base.selection.marks == a0.base.selection.marks == {"mustard bottle": [1], "grey bin": [2]}
    assert a2.base.selection.source == "tracked" and a.steps == 3 and b.steps == 1
