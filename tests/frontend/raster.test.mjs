// raster.js: polygons by the pixel-centre rule (Python fixtures), 8-connected parts (scipy's sizes),
// thick lines and the label growth a cut uses.
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";

import { components, fillPolygon, growLabels, strokeLine } from "../../frontend_assets/annotate/raster.js";
import { decodeRle } from "../../frontend_assets/annotate/rle.js";

const F = JSON.parse(readFileSync(new URL("./fixtures.json", import.meta.url)));

test("fillPolygon matches the pixel-centre rule computed in Python", () => {
  for (const c of F.polygons) {
    const got = fillPolygon(c.pts.map(([x, y]) => ({ x, y })), c.w, c.h);
    const want = decodeRle(c.mask, c.w, c.h);
    const diff = got.reduce((n, v, i) => n + (v !== want[i] ? 1 : 0), 0);
    assert.equal(diff, 0, `polygon ${JSON.stringify(c.pts)}: ${diff} pixels differ`);
  }
});

test("fillPolygon of fewer than three points is empty", () => {
  assert.equal(fillPolygon([{ x: 1, y: 1 }, { x: 3, y: 3 }], 5, 5).reduce((a, b) => a + b, 0), 0);
});

test("components gives scipy's 8-connected part sizes, largest first", () => {
  for (const c of F.rle) {
    const sizes = components(Uint8Array.from(c.rows.flat()), c.w, c.h).map((p) => p.length);
    assert.deepEqual(sizes, c.components);
  }
});

test("strokeLine covers the pixels within half the width of the segment", () => {
  const m = strokeLine({ x: 0, y: 5 }, { x: 10, y: 5 }, 2, 10, 10);
  for (let x = 0; x < 10; x++) { assert.equal(m[4 * 10 + x], 1); assert.equal(m[5 * 10 + x], 1); }
  assert.equal(m[2 * 10 + 5], 0);
  assert.equal(m[7 * 10 + 5], 0);
});

test("growLabels gives cut-line pixels to the neighbouring part and reports what is left", () => {
  const W = 5, H = 1;
  const label = Int32Array.from([1, 0, 0, 0, 2]);
  const left = growLabels(label, [1, 2, 3], W, H, 1);
  assert.deepEqual(Array.from(label), [1, 1, 0, 2, 2]);
  assert.deepEqual(left, [2]);
  assert.deepEqual(growLabels(label, left, W, H), []);
  assert.ok(label[2] === 1 || label[2] === 2);
});
