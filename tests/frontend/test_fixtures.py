"""The committed fixtures the page's Node tests read still match what the Python side computes."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from make_fixtures import OUT, build


def test_fixtures_match_the_python_codec() -> None:
    assert json.loads(OUT.read_text()) == json.loads(json.dumps(build())), (
        "tests/frontend/fixtures.json is stale: run .venv/bin/python tests/frontend/make_fixtures.py")


def test_node_tests_of_the_page_modules_pass() -> None:
    node = shutil.which("node")
    if node is None:
        pytest.fail("node is not installed: the annotation page's module tests need Node.js >= 20 (apt-get install nodejs)")
    here = Path(__file__).parent
    tests = sorted(str(p) for p in here.glob("*.test.mjs"))
    r = subprocess.run([node, "--test", *tests], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
