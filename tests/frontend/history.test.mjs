import assert from "node:assert/strict";
import { test } from "node:test";

import { History } from "../../frontend_assets/annotate/history.js";

test("undo returns the state before the last edit and keeps the current one for redo", () => {
  const h = new History(10);
  h.push("a");
  h.push("b");
  assert.equal(h.undo("c"), "b");
  assert.equal(h.undo("b"), "a");
  assert.equal(h.undo("a"), null);
  assert.equal(h.redo("a"), "b");
  assert.equal(h.redo("b"), "c");
  assert.equal(h.redo("c"), null);
});

test("a new edit forgets what could be redone", () => {
  const h = new History(10);
  h.push("a");
  h.undo("b");
  assert.ok(h.canRedo);
  h.push("a2");
  assert.ok(!h.canRedo);
});

test("the history keeps at most `limit` steps, dropping the oldest", () => {
  const h = new History(3);
  for (const s of ["a", "b", "c", "d"]) h.push(s);
  assert.equal(h.undo("e"), "d");
  assert.equal(h.undo("d"), "c");
  assert.equal(h.undo("c"), "b");
  assert.equal(h.undo("b"), null);
});
