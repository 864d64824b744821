"""`obeyed bench record` on synthetic steps: every stage is timed and the step row is the recorder's own."""

from __future__ import annotations

import pytest
from synthetic_episode import synthetic_step

from obeyed_core.cli import main
from obeyed_core.record.bench import FILE_ROW, time_steps


def test_every_stage_has_a_median_and_the_remainder_is_the_step_minus_the_encoders() -> None:
    ms = time_steps([synthetic_step(i) for i in range(3)], repeats=1)
    assert {"rgb jpeg", "grounded png", "image_annotations", "proposals_message", "step (add_step)"} <= set(ms)
    assert all(v >= 0.0 for k, v in ms.items() if not k.startswith("json"))
    encoders = sum(v for k, v in ms.items() if not k.startswith(("  ", "step", "json", "file")))
    assert ms["json + mcap (step - encoders)"] == pytest.approx(ms["step (add_step)"] - encoders)
    assert ms[FILE_ROW] > 1.0  # two 96 x 128 views of noisy depth do not fit in 1 kB a step


@pytest.mark.parametrize("argv", [["--steps", "0"], ["--repeats", "99"], ["--sizes", "abc"]])
def test_a_bad_command_line_is_one_error_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "record", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("obeyed: error:")
