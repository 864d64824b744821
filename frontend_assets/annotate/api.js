// The studio's annotation API (FastAPI, same origin).
import { S } from "./state.js";

export async function api(path, opts = {}) {
  const init = { headers: {}, ...opts };
  if (opts.body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(opts.body);
  }
  const r = await fetch(path, init);
  let data = null;
  try { data = await r.json(); } catch (e) { data = null; }
  if (!r.ok) {
    const err = new Error(detailText(data && data.detail) || `${r.status} ${r.statusText}`);
    err.status = r.status;
    err.detail = data && data.detail;
    throw err;
  }
  return data;
}

export function detailText(d) {
  if (!d) return "";
  if (typeof d === "string") return d;
  if (d.message) return d.message;
  if (Array.isArray(d)) return d.map((x) => x.msg || JSON.stringify(x)).join("; ");
  return JSON.stringify(d);
}

export const framePath = () =>
  `/api/annotate/episodes/${encodeURIComponent(S.episode)}/frames/${S.frame}/${S.view}`;
