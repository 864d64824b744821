"""scene_io: the `obeyed sim render` folder contract, round trip and validation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from obeyed_core.sim.objects import BIN_NAME
from obeyed_core.sim.scenarios import Scenario, sample_scenario
from obeyed_core.sim.scene_io import load_render, save_render
from obeyed_core.sim.world import SimWorld

pytestmark = pytest.mark.sim

FILES = {f"{v}_{k}" for v in ("base", "wrist") for k in ("rgb.png", "depth.npy", "seg.npy")} | {"scene.json"}


@pytest.fixture
def saved(sim_world: SimWorld, tmp_path: Path):  # noqa: ANN201
    sc = sample_scenario("unseen", seed=7)
    sim_world.reset(sc)
    obs = sim_world.observe(sc.instruction)
    out = save_render(sim_world, sc, tmp_path / "scene")
    return sc, obs, out


def test_round_trip_keeps_every_array_and_pose(sim_world: SimWorld, saved) -> None:  # noqa: ANN001
    sc, obs, out = saved
    assert {p.name for p in out.iterdir()} == FILES  # nothing else (no temp files left behind)
    loaded, scene = load_render(out)
    for view in ("base", "wrist"):
        a, b = obs.frame(view), loaded.frame(view)
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.seg, b.seg)
        np.testing.assert_allclose(a.K, b.K)
        np.testing.assert_allclose(a.T_world_cam, b.T_world_cam)
        assert b.seg_ids == sim_world.segmentation_info()
    np.testing.assert_allclose(loaded.q, obs.q)
    assert loaded.instruction == sc.instruction == scene["instruction"]
    assert scene["target"] == sc.target
    assert Scenario.from_dict(scene["scenario"]) == sc
    objects = {o["name"]: o for o in scene["objects"]}
    assert set(objects) == {*sc.names, BIN_NAME}
    assert objects[BIN_NAME]["kind"] == "bin"
    assert all(objects[n]["kind"] == "object" and objects[n]["seen"] is False for n in sc.names)  # unseen set
    for name, pose in sim_world.object_poses().items():
        np.testing.assert_allclose(objects[name]["pose"], pose, atol=1e-6)
        assert len(pose) == 7 and abs(np.linalg.norm(pose[3:]) - 1) < 1e-5
    raw = json.loads((out / "scene.json").read_text())
    assert all(isinstance(k, str) and set(v) == {"name", "kind"} for k, v in raw["segmentation"].items())


def test_load_render_rejects_broken_folders(saved, tmp_path: Path) -> None:  # noqa: ANN001
    _, _, out = saved
    with pytest.raises(FileNotFoundError, match="no such scene folder"):
        load_render(tmp_path / "nowhere")
    np.save(out / "base_depth.npy", np.zeros((4, 4), np.float64))
    with pytest.raises(ValueError, match="base_depth.npy: dtype float64"):
        load_render(out)
    np.save(out / "base_depth.npy", np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="shape"):
        load_render(out)
    np.save(out / "base_depth.npy", np.zeros((540, 720), np.float32))
    seg = np.load(out / "wrist_seg.npy")
    seg[0, 0] = 9999
    np.save(out / "wrist_seg.npy", seg)
    with pytest.raises(ValueError, match=r"ids \[9999\]"):
        load_render(out)
    (out / "wrist_seg.npy").unlink()
    with pytest.raises(FileNotFoundError, match="missing wrist_seg.npy"):
        load_render(out)
    scene = json.loads((out / "scene.json").read_text())
    scene["cameras"]["base"]["T_world_cam"][0][0] = 3.0
    (out / "scene.json").write_text(json.dumps(scene))
    with pytest.raises(ValueError, match="not a rigid transform"):
        load_render(out)
    (out / "scene.json").write_text("{")
    with pytest.raises(ValueError, match="invalid JSON"):
        load_render(out)
