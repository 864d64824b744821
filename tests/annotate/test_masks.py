"""The mask codec: RLE (compressed COCO strings and uncompressed lists) validated before decoding, one IoU
with one empty-mask rule, label layers packed without quadratic work."""

from __future__ import annotations

import numpy as np
import pytest
from pycocotools import mask as mask_util

from obeyed_core.masks import (
    RleError,
    mask_iou,
    pack_label_layers,
    rle_area,
    rle_decode,
    rle_encode,
    rle_uncompressed,
    validate_rle,
)

H, W = 30, 40


def blob(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = rng.random((H, W)) > 0.6
    m[:, :3] = True  # starts with a run of ones: counts[0] == 0
    return m


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_both_rle_forms_round_trip_and_agree_with_pycocotools(seed: int) -> None:
    m = blob(seed)
    comp, unc = rle_encode(m), rle_uncompressed(m)
    assert np.array_equal(rle_decode(comp), m) and np.array_equal(rle_decode(unc), m)
    theirs = mask_util.decode({"size": [H, W], "counts": comp["counts"].encode()}).astype(bool)
    assert np.array_equal(theirs, m)
    assert validate_rle(comp, height=H, width=W).tolist() == unc["counts"]
    assert rle_area(comp) == rle_area(unc) == int(m.sum())


@pytest.mark.parametrize("fill", [False, True])
def test_uniform_masks_round_trip(fill: bool) -> None:
    m = np.full((H, W), fill)
    assert np.array_equal(rle_decode(rle_encode(m)), m) and np.array_equal(rle_decode(rle_uncompressed(m)), m)


def test_large_counts_round_trip_in_the_compressed_form() -> None:
    big = np.zeros((1000, 900), bool)
    big[400:, 100:] = True
    assert np.array_equal(rle_decode(rle_encode(big)), big)


@pytest.mark.parametrize(
    ("rle", "reason"),
    [
        ({"size": [H, W], "counts": ""}, "sum to 0"),  # short: pycocotools decodes uninitialised memory
        ({"size": [H, W], "counts": rle_encode(blob())["counts"][:-3]}, "sum to"),
        ({"size": [H, W], "counts": [H * W - 5]}, "sum to"),
        ({"size": [H, W], "counts": [H * W, 5]}, "sum to"),
        ({"size": [H, W], "counts": [H * W + 10, -10]}, "negative"),
        ({"size": [H, W], "counts": [2**32, 0]}, r"2\^32"),
        ({"size": [H, W], "counts": [1.5, H * W - 1.5]}, "integers"),
        ({"size": [H, W], "counts": [True, H * W - 1]}, "integers"),
        ({"size": [H, W], "counts": "0\x7f"}, "character"),
        ({"size": [H, W], "counts": "a"}, "ends inside"),  # 'a' = 49 | 0x20: a continuation with no end
        ({"size": [H, W], "counts": "o" * 12 + "0"}, r"2\^32"),  # 13 five-bit groups: overflows
        ({"size": [H, -W], "counts": []}, "size"),
        ({"size": [H], "counts": [H]}, "size"),
        ({"counts": [H * W]}, "size"),
        ({"size": [H, W], "counts": None}, "counts"),
    ],
)
def test_bad_rle_is_refused_with_the_reason(rle: dict, reason: str) -> None:
    with pytest.raises(RleError, match=reason):
        validate_rle(rle)
    with pytest.raises(RleError):
        rle_decode(rle)


def test_a_delta_coded_count_that_goes_negative_is_refused() -> None:
    # counts 10, 20, 5 then a delta of -30 on the 4th (20 - 30 = -10): the string form can say this
    good = rle_encode(blob())["counts"]
    assert validate_rle({"size": [H, W], "counts": good}).min() >= 0
    s = _encode_counts([10, 20, 5, -10, H * W - 25 + 10])
    with pytest.raises(RleError, match="negative"):
        validate_rle({"size": [H, W], "counts": s})


def _encode_counts(counts: list[int]) -> str:
    """COCO's string encoder (maskApi.c rleToString) in Python, able to write invalid counts."""
    out = []
    for i, c in enumerate(counts):
        x = c - counts[i - 2] if i > 2 else c
        more = True
        while more:
            ch = x & 0x1F
            x >>= 5
            more = (x != -1) if (ch & 0x10) else (x != 0)
            if more:
                ch |= 0x20
            out.append(chr(ch + 48))
    return "".join(out)


def test_size_must_match_the_frame() -> None:
    with pytest.raises(RleError, match=r"size \[30, 40\] != frame \[40, 30\]"):
        validate_rle(rle_uncompressed(blob()), height=40, width=30)


def test_one_iou_with_one_empty_rule() -> None:
    a, z = blob(0), np.zeros((H, W), bool)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(z, z) == 1.0  # identical masks always score 1, empty ones too
    assert mask_iou(a, z) == 0.0
    assert mask_iou(a, ~a) == 0.0
    from obeyed_core.eval import grounding

    assert grounding.iou is mask_iou


def test_label_layers_are_overlap_free_and_lossless() -> None:
    rng = np.random.default_rng(3)
    masks = rng.random((40, H, W)) > 0.7
    layers = pack_label_layers(masks)
    back = np.zeros_like(masks)
    for lab in layers:
        ys, xs = np.nonzero(lab)
        back[lab[ys, xs].astype(int) - 1, ys, xs] = True
    assert np.array_equal(back, masks)
    disjoint = np.zeros((3, H, W), bool)
    disjoint[0, :10], disjoint[1, 10:20], disjoint[2, 20:] = True, True, True
    assert len(pack_label_layers(disjoint)) == 1


def test_many_full_frame_masks_get_one_layer_each() -> None:
    full = np.ones((70, H, W), bool)  # 70 > 64: the occupancy bitset needs a second word
    layers = pack_label_layers(full)
    assert len(layers) == 70 and all(int(lab.max()) == k + 1 == int(lab.min()) for k, lab in enumerate(layers))
