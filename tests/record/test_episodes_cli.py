"""`obeyed episodes list`: its JSON line counts every status, the unreadable files by name and reason."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import synthetic_episode as synth

from obeyed_core import cli


def test_list_counts_corrupt_recordings(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = synth.write_episode(tmp_path / "good.mcap", n=3)
    (tmp_path / "garbage.mcap").write_bytes(b"this is not an MCAP file")
    cut = good.read_bytes()
    (tmp_path / "damaged.mcap").write_bytes(cut[: len(cut) // 2] + cut[-64:])  # ends like a finished file
    assert cli.main(["episodes", "list", str(tmp_path)]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["episodes"] == 3 and res["ok"] == 1 and res["corrupt"] == 2
    assert res["crashed"] == 0 and res["recording"] == 0
    assert res["ok"] + res["crashed"] + res["corrupt"] + res["recording"] == res["episodes"]
    reasons = {c["name"]: c["error"] for c in res["corrupt_files"]}
    assert set(reasons) == {"garbage", "damaged"} and "bad magic" in reasons["garbage"]
    assert all(reasons.values())
