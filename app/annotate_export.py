"""The annotation page's export jobs: each export runs in a process of its own, its progress followed here.

The studio's control loop shares the GIL with the web server, so an export in a server thread would slow the
live sim and itself; the job object is what `GET /api/annotate/export/{job}` answers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app.annotate_models import ExportBody

ROOT = Path(__file__).resolve().parent.parent
#: Seconds between two progress reports of an export process (a report per frame-view would flood the pipe).
EXPORT_PROGRESS_EVERY_S = 0.2


@dataclass
class ExportJob:
    """One export's progress as the status route answers it."""


    id: str
    out: Path
    state: str = "running"  # running | done | failed
    phase: str = "starting"  # starting | reading frames | writing files | done | failed
    done: int = 0
    total: int = 0
    error: str = ""
    report: dict[str, Any] | None = None
    started: float = field(default_factory=time.monotonic)
    first_progress: tuple[float, int] | None = None  # (time, done) of the first progress report
    pid: int | None = None

    def progress(self, done: int, total: int, now: float) -> None:
        self.done, self.total = done, total
        if self.first_progress is None:
            self.first_progress = (now, done)
        self.phase = "writing files" if total and done >= total else "reading frames"

    def eta_s(self, now: float) -> float | None:
        """Seconds left of the frame reading at the rate since the first report (the writing after it
        has no count: the phase says when it runs)."""
        if self.first_progress is None or self.phase != "reading frames":
            return 0.0 if self.phase in ("writing files", "done") else None
        t0, d0 = self.first_progress
        rate = (self.done - d0) / max(now - t0, 1e-6)
        return round((self.total - self.done) / rate, 1) if rate > 0 else None

    def json(self) -> dict[str, Any]:
        now = time.monotonic()
        return {"job": self.id, "out": str(self.out), "state": self.state, "phase": self.phase,
                "done": self.done, "total": self.total, "elapsed_s": round(now - self.started, 1),
                "eta_s": self.eta_s(now), "pid": self.pid, "error": self.error, "report": self.report}


class ExportJobs:
    """Export jobs by id; starting one and checking that its folder is free is one step under a lock."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._jobs: dict[str, ExportJob] = {}

    def start(self, out: Path) -> ExportJob | None:
        with self._lock:
            if any(j.state == "running" and j.out == out for j in self._jobs.values()):
                return None
            job = ExportJob(id=uuid.uuid4().hex[:12], out=out)
            self._jobs[job.id] = job
            return job

    def get(self, job_id: str) -> ExportJob | None:
        with self._lock:
            return self._jobs.get(job_id)


def run_export(episodes_dir: Path, body: ExportBody, job: ExportJob) -> None:
    """Run the export in its own process and follow its reports: the studio's control loop shares the GIL
    with this server, so an export in a thread here slows the live sim and itself. A fresh interpreter
    (not multiprocessing, which re-runs an unguarded main script) that reads its arguments from stdin and
    writes one JSON line per report to stdout."""
    args = {"episodes_dir": str(episodes_dir), "out": str(job.out), "fmt": body.format,
            "val_fraction": body.val_fraction, "classes": body.classes, "reviewed_only": body.reviewed_only,
            "views": list(body.views), "every_n": body.every_n, "overwrite": body.overwrite}
    cmd = [sys.executable, "-c", "from app.annotate_export import export_process_main; export_process_main()"]
    path = [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]  # the child imports this same `app`
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    except OSError as e:
        job.error, job.phase, job.state = f"the export process did not start: {e}", "failed", "failed"
        return
    job.pid = proc.pid
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write(json.dumps(args))
    proc.stdin.close()
    for line in proc.stdout:
        apply_report(job, line)
    code = proc.wait()
    if job.state == "running":
        job.error = f"the export process ended without a result (exit code {code})"
        job.phase, job.state = "failed", "failed"


def apply_report(job: ExportJob, line: str) -> None:
    try:
        msg = json.loads(line)
    except ValueError:
        return  # not a report (a library printed to stdout)
    kind = msg.get("kind") if isinstance(msg, dict) else None
    if kind == "progress":
        job.progress(int(msg["done"]), int(msg["total"]), time.monotonic())
    elif kind == "done":
        job.report, job.phase, job.state = msg["report"], "done", "done"
    elif kind == "failed":
        job.error, job.phase, job.state = str(msg["error"]), "failed", "failed"


def export_process_main() -> None:
    """The export process: export_seg with its arguments from stdin, its reports as JSON lines on stdout."""
    from obeyed_core.export.seg import export_seg

    args = json.loads(sys.stdin.read())
    out = sys.stdout
    sys.stdout = sys.stderr  # anything else printed must not mix with the reports
    last = 0.0

    def send(msg: dict[str, Any]) -> None:
        out.write(json.dumps(msg) + "\n")
        out.flush()

    def progress(done: int, total: int) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last >= EXPORT_PROGRESS_EVERY_S or done >= total:
            last = now
            send({"kind": "progress", "done": done, "total": total})

    try:
        report = export_seg(args.pop("episodes_dir"), args.pop("out"), progress=False, on_progress=progress,
                            views=tuple(args.pop("views")), **args)
        send({"kind": "done", "report": plain_json(report.to_json())})
    except Exception as e:
        send({"kind": "failed", "error": f"{type(e).__name__}: {e}"})


def plain_json(x: Any) -> Any:
    """`x` with only JSON's types: dict keys as strings, tuples as lists, anything else as its str()."""
    if isinstance(x, dict):
        return {str(k): plain_json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain_json(v) for v in x]
    return x if isinstance(x, str | int | float | bool) or x is None else str(x)
