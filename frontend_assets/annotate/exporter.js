// The export panel: a YOLO-seg / COCO export job on the server, polled until it ends.
import { api } from "./api.js";
import { isDirty } from "./doc.js";
import { flash } from "./panels.js";
import { $ } from "./state.js";

function request() {
  const req = {
    format: $("ex-format").value, classes: $("ex-classes").value,
    val_fraction: parseFloat($("ex-val").value) || 0, every_n: Math.max(1, parseInt($("ex-every").value, 10) || 1),
    reviewed_only: $("ex-reviewed").checked,
  };
  const name = $("ex-name").value.trim();
  if (name) req.name = name;
  return req;
}
function showProgress(job) {
  const pct = job.total ? Math.round((100 * job.done) / job.total) : 0;
  $("export-progress").firstElementChild.style.width = `${pct}%`;
  const eta = job.phase === "reading frames" && job.eta_s != null ? `, ~${Math.ceil(job.eta_s)} s left` : "";
  $("export-status").textContent =
    `${job.phase}… ${job.done} / ${job.total || "?"} frame-views${eta} → ${job.out}`;
}
function showDone(job) {
  const rep = job.report;
  $("export-progress").firstElementChild.style.width = "100%";
  const tr = rep.splits.train, va = rep.splits.val;
  $("export-status").textContent =
    `Done: ${tr.images} train + ${va.images} val images (${rep.corrected_images} with corrections) → ${job.out}`;
  document.body.dataset.exported = job.out;
}
export async function startExport() {
  if (isDirty()) flash("Note: this frame's unsaved edits are not in the export. Save first to include them.");
  $("export").disabled = true;
  $("export-progress").classList.remove("hidden");
  $("export-status").textContent = "starting…";
  try {
    let job = await api("/api/annotate/export", { method: "POST", body: request() });
    while (job.state === "running") {
      showProgress(job);
      await new Promise((r) => setTimeout(r, 400));
      job = await api(`/api/annotate/export/${job.job}`);
    }
    if (job.state === "done") showDone(job);
    else $("export-status").textContent = `Export failed: ${job.error}`;
  } catch (e) {
    $("export-status").textContent = `Export failed: ${e.message}`;
  } finally {
    $("export").disabled = false;
  }
}
