"""Per-episode statistics exactly as lerobot 0.3.x computes them (lerobot/datasets/compute_stats.py):
min / max / mean / std / count per feature, images sampled and downsampled the way lerobot does, so that
`meta/episodes_stats.jsonl` matches what lerobot itself would write for the same frames."""

from __future__ import annotations

from typing import Any

import numpy as np


def estimate_num_samples(dataset_len: int, min_num_samples: int = 100, max_num_samples: int = 10_000,
                         power: float = 0.75) -> int:
    if dataset_len < min_num_samples:
        min_num_samples = dataset_len
    return max(min_num_samples, min(int(dataset_len**power), max_num_samples))


def sample_indices(data_len: int) -> list[int]:
    """Frames whose images enter the image statistics (all of them up to 100 frames)."""
    num_samples = estimate_num_samples(data_len)
    return np.round(np.linspace(0, data_len - 1, num_samples)).astype(int).tolist()


def auto_downsample_height_width(img: np.ndarray, target_size: int = 150, max_size_threshold: int = 300) -> np.ndarray:
    """C x H x W image strided down to ~`target_size` px, as lerobot does before image statistics."""
    _, height, width = img.shape
    if max(width, height) < max_size_threshold:
        return img
    factor = int(width / target_size) if width > height else int(height / target_size)
    return img[:, ::factor, ::factor]


def feature_stats(array: np.ndarray, axis: int | tuple[int, ...], keepdims: bool) -> dict[str, np.ndarray]:
    return {
        "min": np.min(array, axis=axis, keepdims=keepdims),
        "max": np.max(array, axis=axis, keepdims=keepdims),
        "mean": np.mean(array, axis=axis, keepdims=keepdims),
        "std": np.std(array, axis=axis, keepdims=keepdims),
        "count": np.array([len(array)]),
    }


def image_stats(images: np.ndarray) -> dict[str, np.ndarray]:
    """N x C x H x W uint8 -> per-channel stats of shape [C][1][1] in 0..1 (count stays [N])."""
    st = feature_stats(images, axis=(0, 2, 3), keepdims=True)
    return {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in st.items()}


def serialize_stats(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {f: {k: np.asarray(v).tolist() for k, v in st.items()} for f, st in stats.items()}
