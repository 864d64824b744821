// rle.js against the Python codec (obeyed_core's uncompressed COCO RLE) on shared fixtures.
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";

import { decodeRle, encodeRle } from "../../frontend_assets/annotate/rle.js";

const F = JSON.parse(readFileSync(new URL("./fixtures.json", import.meta.url)));
const rowMajor = (rows) => Uint8Array.from(rows.flat());

test("encodeRle gives the Python codec's counts for every fixture mask", () => {
  for (const c of F.rle) assert.deepEqual(encodeRle(rowMajor(c.rows), c.w, c.h), c.rle);
});

test("decodeRle inverts the Python codec's RLE", () => {
  for (const c of F.rle) assert.deepEqual(decodeRle(c.rle, c.w, c.h), rowMajor(c.rows));
});

test("decodeRle refuses counts that do not cover the image exactly", () => {
  assert.throws(() => decodeRle({ size: [2, 2], counts: [1, 1] }, 2, 2), /cover 2 of 4/);
  assert.throws(() => decodeRle({ size: [2, 2], counts: [3, 3] }, 2, 2), /do not fit/);
  assert.throws(() => decodeRle({ size: [2, 2], counts: [-1, 5] }, 2, 2), /do not fit/);
  assert.throws(() => decodeRle({ size: [3, 2], counts: [6] }, 2, 2), /size 3x2/);
});
