"""Reading speed of the LeRobot reader on 640x480 v2.1 and v3.0 datasets (3 x 100 frames, H.264), written
with the test writers. Run: PYTHONPATH=$PWD .venv/bin/python scripts/measure_dataset_reader.py"""
import sys, time, statistics, random
sys.path.insert(0, "tests/datasets")
import conftest as c
c.H, c.W = 480, 640
from pathlib import Path
import shutil
from obeyed_core.datasets import LeRobotFolder
root = Path("/tmp/measure_ds"); shutil.rmtree(root, ignore_errors=True)
eps = [(100, "pick up the red cube")] * 3
rows = []
for v, fn in (("v2.1", c.write_v21), ("v3.0", c.write_v30)):
    fn(root / v, eps)
    t0 = time.perf_counter(); ds = LeRobotFolder(root / v); t_open = time.perf_counter() - t0
    t0 = time.perf_counter(); ep = ds.episode(2); t_ep = time.perf_counter() - t0
    seq = []
    for i in range(len(ep)):
        t = time.perf_counter(); ep.frame(i, include=("rgb",)); seq.append(time.perf_counter() - t)
    rnd = []
    rng = random.Random(0)
    for _ in range(30):
        i = rng.randrange(len(ep)); t = time.perf_counter(); ep.frame(i, include=("rgb",)); rnd.append(time.perf_counter() - t)
    ep.close()
    rows.append((v, t_open * 1e3, t_ep * 1e3, statistics.median(seq) * 1e3, statistics.median(rnd) * 1e3))
print("| format | open dataset ms | open episode ms | sequential frame (2 views) ms, median | random frame ms, median |")
print("|---|---|---|---|---|")
for r in rows:
    print(f"| {r[0]} | {r[1]:.1f} | {r[2]:.1f} | {r[3]:.1f} | {r[4]:.1f} |")
