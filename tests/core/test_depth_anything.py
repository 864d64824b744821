"""Depth backends: sensor pass-through and Depth Anything loaded from a local folder (a tiny random model)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from obeyed_core.geometry import make_depth
from obeyed_core.geometry.depth import DepthAnythingDepth, SensorDepth, disparity_to_relative_depth
from obeyed_core.types import CameraFrame

W, H = 720, 540


def _frame(depth: np.ndarray | None = None, seed: int = 0) -> CameraFrame:
    rng = np.random.default_rng(seed)
    return CameraFrame(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), np.eye(3), np.eye(4), depth=depth)


def _save_tiny_depth_anything(path: Path, depth_type: str = "relative") -> None:
    """A tiny config (docs/platform-notes.md, offline transformers test models), random weights, plus the PIL processor Depth Anything V2 ships with."""
    from transformers import (
        DepthAnythingConfig,
        DepthAnythingForDepthEstimation,
        Dinov2Config,
        DPTImageProcessorPil,
    )

    backbone = Dinov2Config(
        hidden_size=32, num_hidden_layers=2, num_attention_heads=2, mlp_ratio=2, patch_size=14, image_size=98,
        out_indices=[1, 2], reshape_hidden_states=False,
    )  # fmt: skip
    cfg = DepthAnythingConfig(
        backbone_config=backbone, patch_size=14, reassemble_hidden_size=32, reassemble_factors=[2, 1],
        neck_hidden_sizes=[16, 32], fusion_hidden_size=16, head_hidden_size=8, depth_estimation_type=depth_type,
        max_depth=3,
    )  # fmt: skip
    DepthAnythingForDepthEstimation(cfg).save_pretrained(path)
    DPTImageProcessorPil(
        size={"height": 140, "width": 140}, keep_aspect_ratio=True, ensure_multiple_of=14, resample=3,
        image_mean=[0.485, 0.456, 0.406], image_std=[0.229, 0.224, 0.225], do_pad=False,
    ).save_pretrained(path)  # fmt: skip


@pytest.fixture(scope="module")
def tiny_da(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("transformers")
    p = tmp_path_factory.mktemp("da_tiny")
    _save_tiny_depth_anything(p)
    return p


def test_depth_anything_loads_from_path_and_runs_on_a_720x540_frame(tiny_da: Path) -> None:
    import torch
    from PIL import Image
    from transformers import AutoImageProcessor, AutoModelForDepthEstimation

    backend = make_depth(f"depth-anything:{tiny_da}")
    assert isinstance(backend, DepthAnythingDepth) and backend.name == f"depth-anything:{tiny_da.name}"
    frame = _frame()
    depth, metric = backend.estimate(frame)
    assert metric is False
    assert depth.shape == (H, W) and depth.dtype == np.float32
    assert np.isfinite(depth).all() and depth.min() >= 1.0 and depth.max() <= 2.0
    np.testing.assert_array_equal(depth, backend.estimate(frame)[0])  # deterministic (eval mode)

    # It is the saved model's output, flipped: compare with transformers run by hand on the same folder.
    model = AutoModelForDepthEstimation.from_pretrained(tiny_da).eval()
    proc = AutoImageProcessor.from_pretrained(tiny_da, backend="pil")
    with torch.inference_mode():
        out = model(**proc(images=Image.fromarray(frame.rgb), return_tensors="pt"))
    disp = proc.post_process_depth_estimation(out, target_sizes=[(H, W)])[0]["predicted_depth"].numpy()
    np.testing.assert_allclose(depth, disparity_to_relative_depth(disp), atol=1e-5)
    assert np.corrcoef(depth.ravel(), disp.ravel())[0, 1] < -0.99  # larger disparity = nearer


def test_metric_checkpoint_reports_metric(tmp_path: Path) -> None:
    pytest.importorskip("transformers")
    _save_tiny_depth_anything(tmp_path, "metric")
    depth, metric = make_depth(f"depth-anything:{tmp_path}").estimate(_frame(seed=3))
    assert metric is True and depth.shape == (H, W) and (depth >= 0).all() and depth.max() <= 3.0


def test_disparity_flip_keeps_order_and_stays_positive() -> None:
    disp = np.array([[5.0, 1.0, 3.0, np.nan]])
    rel = disparity_to_relative_depth(disp)
    assert rel[0, 0] == 1.0 and rel[0, 1] == 2.0 and rel[0, 2] == 1.5 and rel[0, 3] == 0.0


def test_missing_transformers_names_the_hf_extra(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "transformers", None)
    with pytest.raises(ImportError, match=r"needs the `hf` extra.*fix: pip install"):
        make_depth(f"depth-anything:{tmp_path}")


def test_sensor_and_sim_pass_metric_depth_through() -> None:
    d = np.full((H, W), 0.8, np.float32)
    d[0, 0], d[0, 1], d[0, 2] = np.nan, -1.0, np.inf
    for spec in ("sim", "sensor"):
        backend = make_depth(spec)
        assert isinstance(backend, SensorDepth)
        out, metric = backend.estimate(_frame(d))
        assert metric is True and out.dtype == np.float32
        assert out[0, :3].tolist() == [0.0, 0.0, 0.0] and out[1, 1] == pytest.approx(0.8)


def test_sensor_without_depth_and_bad_specs_fail_clearly(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no depth image"):
        make_depth("sensor").estimate(_frame())
    with pytest.raises(ValueError, match="does not match"):
        make_depth("sim").estimate(_frame(np.ones((10, 10), np.float32)))
    with pytest.raises(ValueError, match="unknown depth backend"):
        make_depth("lidar")
    with pytest.raises(ValueError, match="PATH"):
        make_depth("depth-anything")
    with pytest.raises(FileNotFoundError):
        make_depth(f"depth-anything:{tmp_path / 'nope'}")
