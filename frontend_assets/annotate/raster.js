// Pure mask geometry on Uint8Array(W * H) row-major masks: polygons and thick lines rasterised by the
// pixel-centre rule (a pixel is inside when its centre (x + 0.5, y + 0.5) is), and 8-connected parts.
// No DOM: the same functions run in the page and under Node's test runner.

// Even-odd fill of a polygon [{x, y}, ...] in image coordinates.
export function fillPolygon(pts, W, H) {
  const m = new Uint8Array(W * H);
  if (pts.length < 3) return m;
  const ys = pts.map((p) => p.y);
  const y0 = Math.max(0, Math.floor(Math.min(...ys))), y1 = Math.min(H - 1, Math.ceil(Math.max(...ys)));
  const xs = [];
  for (let y = y0; y <= y1; y++) {
    const cy = y + 0.5;
    xs.length = 0;
    for (let i = 0, j = pts.length - 1; i < pts.length; j = i++) {
      const a = pts[i], b = pts[j];
      if ((a.y > cy) !== (b.y > cy)) xs.push(a.x + ((cy - a.y) * (b.x - a.x)) / (b.y - a.y));
    }
    xs.sort((p, q) => p - q);
    const row = y * W;
    for (let k = 0; k + 1 < xs.length; k += 2) {
      // centres x + 0.5 in [xs[k], xs[k + 1])
      const xa = Math.max(0, Math.ceil(xs[k] - 0.5)), xb = Math.min(W - 1, Math.ceil(xs[k + 1] - 0.5) - 1);
      for (let x = xa; x <= xb; x++) m[row + x] = 1;
    }
  }
  return m;
}

// The pixels whose centres lie within width / 2 of the segment a-b (a line with round caps).
export function strokeLine(a, b, width, W, H) {
  const m = new Uint8Array(W * H);
  const r = width / 2;
  const x0 = Math.max(0, Math.floor(Math.min(a.x, b.x) - r)), x1 = Math.min(W - 1, Math.ceil(Math.max(a.x, b.x) + r));
  const y0 = Math.max(0, Math.floor(Math.min(a.y, b.y) - r)), y1 = Math.min(H - 1, Math.ceil(Math.max(a.y, b.y) + r));
  const dx = b.x - a.x, dy = b.y - a.y, len2 = dx * dx + dy * dy;
  for (let y = y0; y <= y1; y++) {
    for (let x = x0; x <= x1; x++) {
      const px = x + 0.5 - a.x, py = y + 0.5 - a.y;
      const t = len2 ? Math.max(0, Math.min(1, (px * dx + py * dy) / len2)) : 0;
      const ex = px - t * dx, ey = py - t * dy;
      if (ex * ex + ey * ey <= r * r) m[y * W + x] = 1;
    }
  }
  return m;
}

// 8-connected components (the parts the exporter's contours see): pixel-index arrays, largest first.
export function components(mask, W, H) {
  const label = new Int32Array(W * H);
  const queue = new Int32Array(W * H);
  const comps = [];
  let next = 0;
  for (let p = 0; p < mask.length; p++) {
    if (!mask[p] || label[p]) continue;
    next++;
    let head = 0, tail = 0;
    queue[tail++] = p; label[p] = next;
    while (head < tail) {
      const q = queue[head++];
      const x = q % W, y = (q / W) | 0;
      for (let dy = -1; dy <= 1; dy++) {
        const yy = y + dy;
        if (yy < 0 || yy >= H) continue;
        for (let dx = -1; dx <= 1; dx++) {
          const xx = x + dx;
          if (xx < 0 || xx >= W) continue;
          const r = yy * W + xx;
          if (mask[r] && !label[r]) { label[r] = next; queue[tail++] = r; }
        }
      }
    }
    comps.push(queue.slice(0, tail));
  }
  comps.sort((a, b) => b.length - a.length);
  return comps;
}

// Give the pixels of `todo` (indices) to the labelled part next to them, a few rings at a time, so a cut
// loses no pixel. `label` (Int32Array, 0 = none) is updated in place.
export function growLabels(label, todo, W, H, passes = 12) {
  let rest = todo;
  for (let pass = 0; pass < passes && rest.length; pass++) {
    const got = [], left = [];
    for (const p of rest) {
      const x = p % W, y = (p / W) | 0;
      let l = 0;
      for (let dy = -1; dy <= 1 && !l; dy++) {
        for (let dx = -1; dx <= 1 && !l; dx++) {
          const xx = x + dx, yy = y + dy;
          if (xx >= 0 && yy >= 0 && xx < W && yy < H) l = label[yy * W + xx];
        }
      }
      if (l) got.push([p, l]); else left.push(p);
    }
    for (const [p, l] of got) label[p] = l;
    rest = left;
  }
  return rest;
}
