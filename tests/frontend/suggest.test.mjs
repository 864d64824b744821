// suggest.js: when the segmenter-suggestion control may ask, and what it starts with.
import assert from "node:assert/strict";
import { test } from "node:test";

import { defaultSegmenter, recordedWith, suggestBlocked } from "../../frontend_assets/annotate/suggest.js";

const idle = { busy: false, dirty: false, source: "none", recordSource: null };

test("a frame without an operator's save may ask for a suggestion", () => {
  for (const source of ["none", "proposals", "ground_truth"]) assert.equal(suggestBlocked({ ...idle, source }), "");
  for (const recordSource of ["suggested", "propagated"]) {
    assert.equal(suggestBlocked({ ...idle, source: "correction", recordSource }), "");
  }
});

test("unsaved edits, an operator's save or a running request block it, with the reason", () => {
  assert.match(suggestBlocked({ ...idle, dirty: true }), /Save or discard/);
  for (const recordSource of ["edit", "accept"]) {
    assert.match(suggestBlocked({ ...idle, source: "correction", recordSource }), /operator's save/);
  }
  assert.equal(suggestBlocked({ ...idle, busy: true }), "Busy");
});

test("the control starts with the episode's own segmenter, else tabletop", () => {
  assert.equal(defaultSegmenter({ segmenter: "yolo:w/best.pt" }), "yolo:w/best.pt");
  assert.equal(defaultSegmenter({ segmenter: "" }), "tabletop");
  assert.equal(defaultSegmenter(null), "tabletop");
  assert.match(recordedWith({ segmenter: "sim" }), /segmenter sim/);
  assert.match(recordedWith({}), /does not name/);
});
