"""Layers point one way: the robot model, the planner and the grounded policy load without the simulator."""

from __future__ import annotations

import subprocess
import sys

import pytest

#: Modules a real-robot deployment uses; none may pull in obeyed_core.sim (and with it SAPIEN).
SIM_FREE = [
    "obeyed_core.robot.ur10e",
    "obeyed_core.robot.ik",
    "obeyed_core.robot.capsules",
    "obeyed_core.robot.urdf",
    "obeyed_core.policy.planner",
    "obeyed_core.policy.geometric",
    "obeyed_core.segment.tabletop",
    "obeyed_core.grounding.geometric",
    "obeyed_core.grounding.spatial",
]


@pytest.mark.parametrize("module", SIM_FREE)
def test_module_imports_without_the_simulator(module: str) -> None:
    code = (f"import sys, {module}\n"
            "bad = sorted(m for m in sys.modules if m == 'sapien' or m.startswith('obeyed_core.sim'))\n"
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "", f"importing {module} loads {out.stdout.strip()}"
