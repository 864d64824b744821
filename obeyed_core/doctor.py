"""`obeyed doctor`: what this machine has of what OBEYED Studio needs, and how to fix what is missing.

Rendering is probed in a subprocess: a failed Vulkan device can take the process down with it
(REFERENCE §8), and the probe must report, not crash.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass

SETUP_FIX = "run scripts/setup.sh (it installs system packages and the .venv)"


@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""
    required: bool = True


def _run(cmd: list[str], timeout: float = 120.0) -> tuple[int, str]:
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as e:
        return 1, str(e)
    return p.returncode, (p.stdout + p.stderr).strip()


def check_mesa() -> Check:
    rc, out = _run(["dpkg-query", "-W", "-f=${Version}", "mesa-vulkan-drivers"], timeout=10)
    if rc != 0 or not out:
        return Check("Mesa lavapipe (Vulkan ICD)", False, "mesa-vulkan-drivers not installed", SETUP_FIX)
    major_minor = tuple(int(x) for x in out.split(".")[:2] if x.isdigit())
    ok = major_minor >= (24, 3)
    return Check("Mesa lavapipe (Vulkan ICD)", ok, f"mesa-vulkan-drivers {out}",
                 "" if ok else "apt-get install -t bookworm-backports mesa-vulkan-drivers (REFERENCE §8)")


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


def run_checks(*, with_sim: bool = True) -> list[Check]:
    checks = [
        Check("Python >= 3.11", sys.version_info >= (3, 11), sys.version.split()[0], "install Python 3.11+"),
        check_mesa(),
        check_render(),
    ]
    if with_sim:
        checks.append(check_sim())
    checks += [
        check_browser(),
        check_module("playwright", "playwright (browser tests)", "pip install -e .[dev]", True),
        check_module("viser", "viser (studio UI)", SETUP_FIX, True),
        check_module("fastapi", "fastapi (studio + service)", SETUP_FIX, True),
        check_module("transformers", "extra hf: transformers (Qwen3-VL, Depth Anything)",
                     "pip install -e .[hf]", False),
        check_module("ultralytics", "extra yolo: ultralytics (AGPL-3.0)", "pip install -e .[yolo]", False),
        check_module("ray", "extra ray: Ray cluster batch grounding", "pip install -e .[ray]", False),
        check_module("openpi_client", "openpi-client (compat tests)",
                     "pip install --no-deps openpi-client==0.1.2", False),
    ]
    if importlib.util.find_spec("torchvision") is not None:
        checks.append(Check("torchvision absent (REFERENCE §11)", False, "torchvision is installed",
                            "pip uninstall torchvision: beside CPU torch it breaks transformers' image processors",
                            required=False))
    return checks


def print_report(checks: list[Check]) -> int:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="obeyed doctor")
    for col in ("check", "status", "detail", "fix"):
        table.add_column(col)
    for c in checks:
        status = "[green]ok[/]" if c.ok else ("[red]MISSING[/]" if c.required else "[yellow]optional[/]")
        table.add_row(c.name, status, c.detail, c.fix)
    Console().print(table)
    missing = [c.name for c in checks if c.required and not c.ok]
    if missing:
        print("required parts missing: " + ", ".join(missing))
        return 1
    print("all required parts present")
    return 0
