"""Reading speed of the LeRobot reader on 640x480 v2.1 and v3.0 datasets (3 x 100 frames, H.264), written
with the test writers. Run: PYTHONPATH=$PWD .venv/bin/python scripts/measure_dataset_reader.py"""

import random
import shutil
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, "tests/datasets")
import conftest as c  # noqa: E402 - the test writers, from the path above

from obeyed_core.datasets import LeRobotFolder  # noqa: E402

c.H, c.W = 480, 640
ROOT = Path("/tmp/measure_ds")


def _ms_since(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def measure(version: str, write) -> tuple[str, float, float, float, float]:  # noqa: ANN001
    write(ROOT / version, [(100, "pick up the red cube")] * 3)
    t0 = time.perf_counter()
    ds = LeRobotFolder(ROOT / version)
    t_open = _ms_since(t0)
    t0 = time.perf_counter()
    ep = ds.episode(2)
    t_ep = _ms_since(t0)
    seq = []
    for i in range(len(ep)):
        t0 = time.perf_counter()
        ep.frame(i, include=("rgb",))
        seq.append(_ms_since(t0))
    rng, rnd = random.Random(0), []
    for _ in range(30):
        i = rng.randrange(len(ep))
        t0 = time.perf_counter()
        ep.frame(i, include=("rgb",))
        rnd.append(_ms_since(t0))
    ep.close()
    return version, t_open, t_ep, statistics.median(seq), statistics.median(rnd)


def main() -> None:
    shutil.rmtree(ROOT, ignore_errors=True)
    rows = [measure("v2.1", c.write_v21), measure("v3.0", c.write_v30)]
    print("| format | open dataset ms | open episode ms | sequential frame (2 views) ms, median | random frame ms, median |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.1f} | {r[2]:.1f} | {r[3]:.1f} | {r[4]:.1f} |")


if __name__ == "__main__":
    main()
