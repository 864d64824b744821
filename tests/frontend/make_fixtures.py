"""Shared fixtures for the annotation page's pure modules, computed by the Python side.

`fixtures.json` holds masks with the project's RLE codec applied, polygons rasterised by the pixel-centre
rule (a pixel is inside when its centre is, by the even-odd rule; a centre exactly on an edge belongs to the
span it starts, as in scanline fills), and 8-connected component sizes (scipy). Node's test
runner checks the page's rle.js / raster.js against it (tests/frontend/*.test.mjs); test_fixtures.py checks
that this file still matches what the Python side computes. Regenerate with
`.venv/bin/python tests/frontend/make_fixtures.py`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import ndimage

from obeyed_core.masks import rle_decode, rle_uncompressed

OUT = Path(__file__).with_name("fixtures.json")


def _masks(rng: np.random.Generator) -> list[np.ndarray]:
    h, w = 5, 7
    out = [np.zeros((h, w), bool), np.ones((h, w), bool), np.zeros((1, 1), bool), np.ones((1, 1), bool)]
    one = np.zeros((h, w), bool)
    one[2, 3] = True
    out.append(one)
    out += [rng.random((h, w)) < p for p in (0.2, 0.5, 0.8)]
    out += [rng.random((23, 31)) < 0.5, rng.random((40, 9)) < 0.3]
    return out


def _polygons(rng: np.random.Generator) -> list[dict]:
    cases = [
        {"w": 20, "h": 15, "pts": [[2.25, 3.25], [15.75, 2.25], [17.25, 12.75], [4.75, 11.25]]},  # convex quad
        {"w": 20, "h": 15, "pts": [[1.25, 1.25], [18.25, 1.25], [18.25, 13.25], [10.25, 6.25], [1.25, 13.25]]},  # concave
        {"w": 12, "h": 12, "pts": [[-3.25, -2.25], [14.25, 5.25], [-1.25, 15.25]]},  # beyond the image
        {"w": 16, "h": 16, "pts": [[2.25, 2.25], [13.25, 13.25], [13.25, 2.25], [2.25, 13.25]]},  # self-crossing
    ]
    for _ in range(6):
        n = int(rng.integers(3, 9))
        pts = (rng.random((n, 2)) * [30, 20] + rng.random((n, 2)) * 0.01).round(3)
        cases.append({"w": 30, "h": 20, "pts": pts.tolist()})
    for c in cases:
        yy, xx = np.mgrid[0 : c["h"], 0 : c["w"]]
        centres = np.stack([xx.ravel() + 0.5, yy.ravel() + 0.5], 1)
        inside = _even_odd(np.asarray(c["pts"], float), centres)
        c["mask"] = rle_uncompressed(inside.reshape(c["h"], c["w"]))
    return cases


def _even_odd(pts: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Inside when an odd number of edges cross the row strictly to the right of the centre."""
    inside = np.zeros(len(centres), bool)
    for (ax, ay), (bx, by) in zip(pts, np.roll(pts, 1, 0), strict=True):
        crosses = (ay > centres[:, 1]) != (by > centres[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x = ax + (centres[:, 1] - ay) * (bx - ax) / (by - ay)
        inside ^= crosses & (centres[:, 0] < x)
    return inside


def build() -> dict:
    rng = np.random.default_rng(7)
    rle = []
    for m in _masks(rng):
        enc = rle_uncompressed(m)
        assert np.array_equal(rle_decode(enc), m)
        lab, n = ndimage.label(m, structure=np.ones((3, 3), int))
        sizes = sorted((int((lab == i).sum()) for i in range(1, n + 1)), reverse=True)
        rle.append({"h": m.shape[0], "w": m.shape[1], "rows": m.astype(int).tolist(), "rle": enc, "components": sizes})
    return {"rle": rle, "polygons": _polygons(rng)}


if __name__ == "__main__":
    OUT.write_text(json.dumps(build(), indent=None, separators=(",", ":")) + "\n")
    print(f"wrote {OUT}")
