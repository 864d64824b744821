// doc.js edits on a document with no page around it: merge, split, exclusive painting, undo / redo.
import assert from "node:assert/strict";
import { beforeEach, test } from "node:test";

import * as doc from "../../frontend_assets/annotate/doc.js";
import { S } from "../../frontend_assets/annotate/state.js";

const W = 6, H = 4;
function mask(cells) { const m = new Uint8Array(W * H); for (const [x, y] of cells) m[y * W + x] = 1; return m; }
const area = (id) => doc.byId(id).mask.reduce((a, b) => a + b, 0);

beforeEach(() => {
  S.W = W; S.H = H; S.exclusive = true; S.history.clear();
  S.instances = [
    { id: 1, cls: "object", name: "a", mask: mask([[0, 0], [1, 0]]) },
    { id: 2, cls: "object", name: "b", mask: mask([[4, 3], [5, 3]]) },
  ];
  S.selected = [];
  S.savedRef = S.instances.slice();
});

test("merge keeps the lowest number and the union of the masks; undo restores both", () => {
  S.selected = [2, 1];
  doc.mergeSelected();
  assert.deepEqual(S.instances.map((i) => i.id), [1]);
  assert.equal(area(1), 4);
  assert.ok(doc.isDirty());
  doc.undo();
  assert.deepEqual(S.instances.map((i) => i.id), [1, 2]);
  assert.equal(area(1), 2);
  assert.ok(!doc.isDirty());
  doc.redo();
  assert.deepEqual(S.instances.map((i) => i.id), [1]);
});

test("split makes one instance per 8-connected part, the largest keeping the id", () => {
  S.instances = [{ id: 1, cls: "object", name: "a", mask: mask([[0, 0], [1, 0], [1, 1], [5, 3]]) }];
  S.selected = [1];
  doc.splitSelected();
  assert.deepEqual(S.instances.map((i) => [i.id, i.mask.reduce((a, b) => a + b, 0)]), [[1, 3], [2, 1]]);
});

test("an added region takes its pixels from the other instances when painting is exclusive", () => {
  doc.addRegion(1, mask([[4, 3], [3, 3]]));
  assert.equal(area(1), 4);
  assert.equal(area(2), 1);
  S.exclusive = false;
  doc.addRegion(2, mask([[0, 0]]));
  assert.equal(area(1), 4);
});

test("an edit copies the instance, so the saved reference and history snapshots stay unchanged", () => {
  const before = S.instances[0];
  doc.pushUndo();
  doc.addRegion(1, mask([[2, 2]]));
  assert.notEqual(S.instances[0], before);
  assert.equal(before.mask.reduce((a, b) => a + b, 0), 2);
});

test("server form round-trips through the RLE codec", () => {
  const wire = doc.toServer();
  S.instances = doc.fromServer(wire);
  assert.deepEqual(doc.toServer(), wire);
});
