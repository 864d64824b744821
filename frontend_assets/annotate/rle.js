// COCO run-length encoding, uncompressed form: column-major runs, the first run counts zeros.
// The same codec as obeyed_core's mask module (tests/frontend checks both on shared fixtures).
// Masks are Uint8Array(W * H), row-major, 1 = inside.

export function decodeRle(rle, W, H) {
  const [h, w] = rle.size;
  if (h !== H || w !== W) throw new Error(`RLE of size ${h}x${w} for a ${H}x${W} image`);
  const m = new Uint8Array(W * H);
  let idx = 0, val = 0;
  for (const c of rle.counts) {
    if (!Number.isInteger(c) || c < 0 || idx + c > W * H) throw new Error("RLE counts do not fit the image");
    if (val) {
      for (let k = idx; k < idx + c; k++) {
        const x = (k / H) | 0, y = k - x * H;
        m[y * W + x] = 1;
      }
    }
    idx += c;
    val ^= 1;
  }
  if (idx !== W * H) throw new Error(`RLE counts cover ${idx} of ${W * H} pixels`);
  return m;
}

export function encodeRle(m, W, H) {
  const counts = [];
  let cur = 0, run = 0;
  for (let x = 0; x < W; x++) {
    for (let y = 0; y < H; y++) {
      const v = m[y * W + x] ? 1 : 0;
      if (v !== cur) { counts.push(run); run = 0; cur = v; }
      run++;
    }
  }
  counts.push(run);
  return { size: [H, W], counts };
}
