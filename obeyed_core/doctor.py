"""`obeyed doctor`: what this machine has of what OBEYED Studio needs, and how to fix what is missing.

Each check imports and calls what it reports on, in a subprocess with a timeout: a failed Vulkan device can
take the process down with it, and a broken binary stack (a torchvision built for another torch raises
"operator torchvision::nms does not exist" on import) must be reported, never crash doctor or hang it.
A probe counts as passed only when it exits 0 and prints its final `PROBE OK` line; an extra that is
installed but fails its probe is BROKEN (exit status 1), one that is absent is optional.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from obeyed_core.extras import EXTRA_FIX

SETUP_FIX = "run scripts/setup.sh (it installs system packages and the .venv)"


@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""
    required: bool = True
    broken: bool = False  # installed, but its probe failed

    @property
    def status(self) -> str:
        if self.ok:
            return "ok"
        if self.broken:
            return "TIMEOUT" if "timed out" in self.detail else "BROKEN"
        return "MISSING" if self.required else "optional"


def _run(cmd: list[str], timeout: float = 120.0) -> tuple[int, str]:
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return 1, f"probe timed out after {timeout:.0f} s (a hung import, or a very busy machine: retry)"
    except OSError as e:
        return 1, str(e)
    return p.returncode, (p.stdout + p.stderr).strip()


def check_mesa() -> Check:
    rc, out = _run(["dpkg-query", "-W", "-f=${Version}", "mesa-vulkan-drivers"], timeout=10)
    if rc != 0 or not out:
        return Check("Mesa lavapipe (Vulkan ICD)", False, "mesa-vulkan-drivers not installed", SETUP_FIX)
    major_minor = tuple(int(x) for x in out.split(".")[:2] if x.isdigit())
    ok = major_minor >= (24, 3)
    return Check("Mesa lavapipe (Vulkan ICD)", ok, f"mesa-vulkan-drivers {out}",
                 "" if ok else "apt-get install -t bookworm-backports mesa-vulkan-drivers (lavapipe needs >= 24.3)")


_RENDER_PROBE = """
import sapien, numpy as np
s = sapien.Scene()
b = s.create_actor_builder(); b.add_box_visual(half_size=[0.1] * 3); b.build_static()
c = s.add_camera("probe", 64, 48, 1.0, 0.01, 10.0); c.set_entity_pose(sapien.Pose([-1, 0, 0]))
s.update_render(); c.take_picture()
print("device:", sapien.render.get_device_summary().splitlines()[0])
print("picture:", c.get_picture("Color").shape)
"""


def check_render() -> Check:
    rc, out = _run([sys.executable, "-c", _RENDER_PROBE], timeout=180)
    dev = next((ln for ln in out.splitlines() if ln.startswith("device:")), "")
    if rc == 0 and "picture:" in out:
        return Check("SAPIEN rendering (Vulkan device)", True, dev.removeprefix("device: ") or "ok")
    tail = out.splitlines()[-1] if out else f"exit code {rc}"
    return Check("SAPIEN rendering (Vulkan device)", False, tail, SETUP_FIX + "; needs Mesa >= 24.3")


def check_sim() -> Check:
    probe = (
        "from obeyed_core.sim.world import SimWorld, WorldConfig\n"
        "from obeyed_core.sim.scenarios import sample_scenario\n"
        "w = SimWorld(WorldConfig(width=160, height=120))\n"
        "w.reset(sample_scenario('distractors', k=1, seed=0))\n"
        "o = w.observe('probe')\n"
        "print('ids:', len(o.base.seg_ids), 'q:', o.q.shape)\n"
    )
    rc, out = _run([sys.executable, "-c", probe], timeout=300)
    if rc == 0 and "ids:" in out:
        return Check("sim world (UR10e tabletop)", True, out.splitlines()[-1])
    return Check("sim world (UR10e tabletop)", False, (out.splitlines() or ["failed"])[-1], SETUP_FIX)


def check_browser() -> Check:
    path = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
    if not path:
        return Check("Chromium (browser tests)", False, "not found", "apt-get install chromium")
    rc, out = _run([path, "--version"], timeout=30)
    return Check("Chromium (browser tests)", rc == 0, out.splitlines()[0] if out else path,
                 "" if rc == 0 else "apt-get install chromium")


def check_module(name: str, what: str, fix: str, required: bool) -> Check:
    found = importlib.util.find_spec(name) is not None
    version = ""
    if found:
        try:
            from importlib.metadata import version as v

            version = v({"openpi_client": "openpi-client", "cv2": "opencv-python-headless"}.get(name, name))
        except Exception:  # noqa: BLE001 - a missing dist-info only loses the version string
            version = "installed"
    return Check(what, found, version or "not installed", "" if found else fix, required)


PROBE_OK = "PROBE OK"

#: What each extra's probe imports and calls; the last line prints PROBE_OK only when all of it worked.
EXTRA_PROBES: dict[str, str] = {
    "yolo": """
import os, tempfile
import torch, torchvision
from torchvision.ops import nms
keep = nms(torch.tensor([[0., 0., 10., 10.], [1., 1., 10., 10.], [20., 20., 30., 30.]]),
           torch.tensor([0.9, 0.8, 0.7]), 0.5)
assert keep.tolist() == [0, 2], f"torchvision nms gave {keep.tolist()}"
from obeyed_core.extras import configure_offline
configure_offline(os.environ.get("YOLO_CONFIG_DIR") or None)
import ultralytics
from ultralytics import YOLO
m = YOLO("yolo11n-seg.yaml")  # the architecture file: built offline, no download
with torch.inference_mode():
    m.model.eval()(torch.zeros(1, 3, 64, 64))
print("torch", torch.__version__, "torchvision", torchvision.__version__, "ultralytics", ultralytics.__version__)
""",
    "hf": """
import torch, transformers
from transformers.models.qwen3_vl.processing_qwen3_vl import Qwen3VLProcessor
from transformers.models.qwen3_vl.video_processing_qwen3_vl import Qwen3VLVideoProcessor
from transformers.models.qwen3_vl.modeling_qwen3_vl import Qwen3VLForConditionalGeneration
assert Qwen3VLVideoProcessor.__module__.endswith("video_processing_qwen3_vl")
print("transformers", transformers.__version__, "torch", torch.__version__, "(Qwen3-VL processor classes)")
""",
    "ray": """
import ray
print("ray", ray.__version__)
""",
}  # fmt: skip

EXTRA_NAMES = {"yolo": "extra yolo: torchvision nms + ultralytics model build (AGPL-3.0)",
               "hf": "extra hf: transformers Qwen3-VL processor", "ray": "extra ray: Ray cluster batch grounding"}
EXTRA_MODULES = {"yolo": "ultralytics", "hf": "transformers", "ray": "ray"}


def check_extra(extra: str, *, timeout: float = 300.0) -> Check:
    """Run the extra's probe in a subprocess: ok only when it exits 0 and prints PROBE_OK.

    On an idle 2-core machine each probe takes about 10 s; the timeout allows for a busy one.
    """
    name, fix = EXTRA_NAMES[extra], EXTRA_FIX[extra]
    if importlib.util.find_spec(EXTRA_MODULES[extra]) is None:
        return Check(name, False, "not installed", fix, required=False)
    rc, out = _run([sys.executable, "-c", EXTRA_PROBES[extra] + f"\nprint({PROBE_OK!r})\n"], timeout=timeout)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    if rc == 0 and lines and lines[-1] == PROBE_OK:
        return Check(name, True, lines[-2] if len(lines) > 1 else "ok", required=False)
    why = next((ln for ln in reversed(lines) if "rror" in ln or "timed out" in ln),
               lines[-1] if lines else f"exit {rc}")
    return Check(name, False, why[:200], fix, required=False, broken=True)


def run_checks(*, with_sim: bool = True) -> list[Check]:
    checks = [
        Check("Python >= 3.11", sys.version_info >= (3, 11), sys.version.split()[0], "install Python 3.11+"),
        check_mesa(),
    ]
    with ThreadPoolExecutor(max_workers=4) as pool:  # the probes are subprocesses: run them side by side
        slow = [pool.submit(check_render)]
        if with_sim:
            slow.append(pool.submit(check_sim))
        extras = [pool.submit(check_extra, e) for e in ("yolo", "hf", "ray")]
        checks += [f.result() for f in slow]
        checks += [
            check_browser(),
            check_module("playwright", "playwright (browser tests)", "pip install -e .[dev]", True),
            check_module("viser", "viser (studio UI)", SETUP_FIX, True),
            check_module("fastapi", "fastapi (studio + service)", SETUP_FIX, True),
        ]
        checks += [f.result() for f in extras]
    checks.append(check_module("openpi_client", "openpi-client (compat tests)",
                               "pip install --no-deps openpi-client==0.1.2", False))
    return checks


def print_report(checks: list[Check]) -> int:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="obeyed doctor")
    for col in ("check", "status", "detail", "fix"):
        table.add_column(col)
    for c in checks:
        colour = {"ok": "green", "optional": "yellow"}.get(c.status, "red")
        table.add_row(c.name, f"[{colour}]{c.status}[/]", c.detail, c.fix)
    Console().print(table)
    missing = [c.name for c in checks if c.required and not c.ok]
    broken = [c.name for c in checks if c.broken]
    for c in checks:
        if not c.ok and c.fix:
            print(f"fix {c.name}: {c.fix}")
    if missing or broken:
        print("; ".join(filter(None, ["required parts missing: " + ", ".join(missing) if missing else "",
                                      "installed but broken: " + ", ".join(broken) if broken else ""])))
        return 1
    print("all required parts present")
    return 0
