"""`obeyed bench parse`: the answer parser's time on long degenerate answers (a looping VLM's output).

Each input is one short unit repeated to `chars` characters; the table gives the median over `repeats`
calls of `parse_selection` and of `parse_names`, in CPU time of the calling thread (on a shared machine wall
time mostly measures the other processes). The target is < 50 ms at 50,000 characters for every input.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

from obeyed_core.benchtime import median_ms
from obeyed_core.vlm.parse import parse_names, parse_selection

#: Units a looping model repeats, and the shapes that were quadratic before (stars, spaces, open braces).
UNITS = ("*", " ", "{", "[", "'", '"', "{a", "a ", "a:", "{x,", "x\n", "- *", "1", ": ", "{'", "\\",
         '{"ketchup bottle": [1], ')
NAMES = ["ketchup bottle", "grey bin"]


def bench_parse(chars: int = 50_000, repeats: int = 5) -> dict:
    rows: list[dict[str, Any]] = []
    for unit in UNITS:
        text = (unit * (chars // len(unit) + 1))[:chars]
        sel = median_ms(partial(parse_selection, text, NAMES, range(1, 13)), repeats, clock=time.thread_time)
        names = median_ms(partial(parse_names, text), repeats, clock=time.thread_time)
        rows.append({"unit": unit, "selection_ms": round(sel, 2), "names_ms": round(names, 2)})
    worst = max(max(r["selection_ms"], r["names_ms"]) for r in rows)
    return {"chars": chars, "repeats": repeats, "rows": rows, "worst_ms": round(worst, 2)}


def print_parse_table(res: dict, console) -> None:  # noqa: ANN001
    from rich.table import Table

    table = Table(title=f"answer parser, {res['chars']:,} characters, median CPU ms of {res['repeats']}")
    for col in ("repeated unit", "parse_selection ms", "parse_names ms"):
        table.add_column(col, justify="right")
    for r in res["rows"]:
        table.add_row(repr(r["unit"]), f"{r['selection_ms']:.2f}", f"{r['names_ms']:.2f}")
    console.print(table)
