"""Every bad command line ends in one `obeyed: error:` line and a non-zero exit: no traceback, no hang.

Each line runs `python -m obeyed_core.cli` in a subprocess with a timeout (a server that starts anyway, or a
thread that dies leaving the process up, fails by timing out).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT_S = 90


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    tmp = tmp_path_factory.mktemp("cli_errors")
    (tmp / "a_file").write_text("not a folder\n")
    (tmp / "garbage.mcap").write_bytes(b"\0not an mcap file" * 8)
    (tmp / "empty_dir").mkdir()
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    yield {"TMP": str(tmp), "BUSY": str(busy.getsockname()[1])}
    busy.close()


BAD = [
    # servers: ports, hosts, tokens, backend specs (checked before anything starts)
    "studio --port 99999",
    "studio --port 0",
    "studio --port {BUSY}",
    "studio --port 65535",  # the API would need 65536
    "studio --host 0.0.0.0",
    "studio --host no-such-host.invalid",
    "studio --size 100000x100000",
    "studio --size huge",
    "serve grounding --port 99999",
    "serve grounding --port {BUSY}",
    "serve grounding --segmenter nosuch",
    "serve grounding --vlm nosuch",
    "serve grounding --depth nosuch",
    "serve grounding --vlm hf:{TMP}/no-model",
    "serve grounding --segmenter yolo:{TMP}/no-weights.pt",
    "serve grounding --host 0.0.0.0 --token short",
    "serve grounding --mode nosuch",
    # episodes
    "episodes list {TMP}/missing",
    "episodes list {TMP}/a_file",
    "episodes check {TMP}/missing.mcap",
    "episodes check {TMP}/empty_dir",
    # sim
    "sim render --scenario distractors --size 100000x100000 --out {TMP}/r",
    "sim render --scenario distractors --size 720by540 --out {TMP}/r",
    "sim render --scenario distractors --k 5 --out {TMP}/r",
    "sim render --scenario distractors --k -1 --out {TMP}/r",
    "sim render --scenario nosuch --out {TMP}/r",
    "sim render --scenario distractors --background nosuch --out {TMP}/r",
    "sim render --scenario distractors --out {TMP}/a_file",
    "sim demo --scenario distractors --record {TMP}/a_file",
    "sim demo --scenario distractors --episodes -1",
    "sim demo --scenario distractors --k 5",
    "sim demo --scenario distractors --policy nosuch",
    "sim demo --scenario distractors --max-steps 0",
    "sim demo --scenario distractors --size 10x10",
    # grounding
    "ground --scene {TMP}/missing --out {TMP}/g",
    "ground --scene {TMP}/empty_dir --out {TMP}/g",
    "ground-episodes --episodes {TMP}/missing --out {TMP}/ge",
    "eval grounding --scenario distractors --segmenter nosuch --episodes 1",
    "eval grounding --scenario distractors --episodes 0",
    # data
    "export seg --episodes {TMP}/missing --out {TMP}/s",
    "export seg --episodes {TMP}/empty_dir --out {TMP}/s --val-fraction 2",
    "export lerobot --episodes {TMP}/missing --out {TMP}/l",
    "train seg --data {TMP}/missing",
    # benches
    "bench sim --sizes 100000x1",
    "bench parse --chars 0",
    "bench grounding --size abc",
    "bench marks --n 0",
    "bench marks --sizes abc",
    "bench grounding --cycles 0",
    "bench studio --size abc",
    "bench studio --scene-rate 3hz",
    # the command tree itself
    "nosuch",
    "",
]


def _run(line: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    args = line.format(**env).split()
    e = {**os.environ, "PYTHONPATH": str(ROOT), "OBEYED_TOKEN": ""}
    return subprocess.run([sys.executable, "-m", "obeyed_core.cli", *args], capture_output=True, text=True,
                          timeout=TIMEOUT_S, env=e, cwd=env["TMP"], stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("line", BAD)
def test_bad_command_line_is_one_error_line(line: str, env: dict[str, str]) -> None:
    try:
        r = _run(line, env)
    except subprocess.TimeoutExpired:
        pytest.fail(f"`obeyed {line}` hung (still running after {TIMEOUT_S} s)")
    assert r.returncode != 0, f"`obeyed {line}` exited 0:\n{r.stderr[-2000:]}"
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("obeyed: error:")]
    assert len(errors) == 1, f"`obeyed {line}`: expected one 'obeyed: error:' line in\n{r.stderr[-2000:]}"


@pytest.mark.sim
def test_full_disk_during_recording_is_one_line_and_keeps_the_partial_file(
        sim_world, monkeypatch, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    """ENOSPC from the file half-way: one error line naming the fix, and the partial file kept and readable."""
    import errno

    from obeyed_core import cli

    LIMIT = 60_000  # noqa: N806 - half of what this episode writes
    from obeyed_core.record import writer

    monkeypatch.setattr(cli.common, "world", lambda args: sim_world)
    real_write = writer._UnbufferedFile.write
    written = {"bytes": 0}

    def filling_write(self, data):  # noqa: ANN001, ANN202 - the disk fills after LIMIT bytes
        if written["bytes"] > LIMIT:
            raise OSError(errno.ENOSPC, "No space left on device")
        written["bytes"] += len(data)
        return real_write(self, data)

    monkeypatch.setattr(writer._UnbufferedFile, "write", filling_write)
    eps = tmp_path / "eps"
    code = cli.main(["sim", "demo", "--scenario", "absent", "--episodes", "1", "--no-ground", "--record", str(eps)])
    err = capsys.readouterr().err
    assert code != 0
    lines = [ln for ln in err.splitlines() if ln.startswith("obeyed: error:")]
    assert len(lines) == 1 and "No space left" in lines[0] and "--recover" in lines[0], err
    assert "Traceback" not in err
    monkeypatch.setattr(writer._UnbufferedFile, "write", real_write)
    parts = list(eps.glob("*.mcap.part")) + list(eps.glob("*.mcap"))
    assert parts, "the partial recording is gone"
    from obeyed_core.record.catalog import check_episode

    # What reached the disk is kept and opens (how many steps survive depends on the writer's chunking: this
    # episode is one chunk, so none here); the catalog reports it as a crashed recording, not an exception.
    report = check_episode(parts[0])
    assert "crashed" in report.text() or report.ok, report.text()
