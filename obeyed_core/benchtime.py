"""The median time of a call, for the `obeyed bench` commands: one helper, the clock chosen per bench.

`time.perf_counter` (wall) where the figure is a latency the user waits for (a render); `time.process_time`
or `time.thread_time` (CPU) where other jobs on a shared machine would otherwise be measured too.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np


def median_ms(fn: Callable[[], Any], n: int, *, warmup: int = 0,
              clock: Callable[[], float] = time.perf_counter) -> float:
    """Median ms of `n` calls of `fn` on `clock`, after `warmup` untimed calls."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(n):
        t0 = clock()
        fn()
        ts.append(clock() - t0)
    return float(np.median(ts) * 1000.0)
