"""`obeyed dataset info|stats|map|flag|ground` (JSON last line, one-line errors) and the still / jerky rules."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from obeyed_core import cli
from obeyed_core.datasets.mapping import sidecar_path
from obeyed_core.datasets.stats import dataset_stats


def _last_json(capsys) -> dict:  # noqa: ANN001
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_still_and_jerky() -> None:
    t = np.linspace(0, 1, 20)[:, None]
    smooth = np.hstack([t, 2 * t])  # moves steadily
    still = np.full((20, 2), 0.3) + 1e-6 * np.arange(20)[:, None]
    jerky = smooth.copy()
    jerky[10] += 0.4  # one spike
    rows = [(0, "a", smooth, 2.0), (1, "a", smooth * 1.1, 2.0), (2, "a", still, 2.0), (3, "b", jerky, 2.0),
            (4, "b", smooth[:3], 0.3)]
    st = dataset_stats(rows, fps=10)
    assert st.still == [2] and st.jerky == [3]
    assert st.lengths == {"min": 3.0, "median": 20.0, "mean": 16.6, "max": 20.0}
    assert np.isnan(st.episodes[4].jerk) and not st.episodes[4].jerky  # too short for a third difference


def test_info_stats_map_flag(make_dataset, capsys) -> None:  # noqa: ANN001
    root = make_dataset("v3.0")
    assert cli.main(["dataset", "info", str(root)]) == 0
    out = capsys.readouterr()
    info = json.loads(out.out.strip().splitlines()[-1])
    assert info["kind"] == "lerobot v3.0" and info["episodes"] == 3 and info["frames"] == 15
    assert info["mapping"]["base"] == "observation.images.front" and info["mapping"]["guessed"] is True
    assert "pick up the red cube" in out.err and "guessed" in out.err

    assert cli.main(["dataset", "stats", str(root)]) == 0
    st = _last_json(capsys)
    assert st["episodes"] == 3 and st["lengths"]["max"] == 6 and st["still"] == [] and "thresholds" in st

    assert cli.main(["dataset", "map", str(root), "--base", "observation.images.wrist", "--wrist",
                     "observation.images.front", "--joints", "0,1,2,3,4,5", "--gripper", "6"]) == 0
    m = _last_json(capsys)["mapping"]
    assert m["base"] == "observation.images.wrist" and m["guessed"] is False
    assert json.loads(sidecar_path(root).read_text())["mapping"] == m

    assert cli.main(["dataset", "flag", str(root), "2", "--flag", "bad", "--note", "dropped the cube"]) == 0
    assert _last_json(capsys)["flag"] == "bad"
    assert cli.main(["dataset", "info", str(root)]) == 0
    assert "dropped the cube" in capsys.readouterr().err


def test_errors_are_one_line(make_dataset, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    root = make_dataset("v2.1")
    cases = [
        (["dataset", "info", str(tmp_path / "nope")], "does not exist"),
        (["dataset", "map", str(root), "--wrist", "observation.images.side"], "camera key 'observation.images.side'"),
        (["dataset", "flag", str(root), "9", "--flag", "bad"], "no episode 9"),
        (["dataset", "map", str(root), "--joints", "a,b"], "expected comma-separated dimension numbers"),
        (["dataset", "ground", str(root), "--out", str(tmp_path / "o"), "--segmenter", "tabletop", "--vlm",
          "openai:http://127.0.0.1:9/v1", "--depth", "depth-anything:/x"], "tabletop needs metric depth"),
    ]
    for argv, msg in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("obeyed: error:") and msg in err[0], err
    assert not sidecar_path(root).exists() and not (tmp_path / "o").exists()
