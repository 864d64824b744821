"""The evaluation report's plots: our rates with 95 % Wilson intervals beside the paper's, as PNG files.

Each plot reads the tables `obeyed_core.eval.report.build_tables` makes (nothing else) and is written
atomically; matplotlib is imported only when a plot is drawn, headless (Agg).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from obeyed_core import atomic
from obeyed_core.eval.published import ABLATION_COLUMNS, PAPER


def render_plots(t: dict, folder: Path) -> dict[str, Path]:
    """Every plot of the report into `folder`: name -> the PNG written."""
    return {"distractors": plot_distractors(t, folder / "distractors.png"),
            "absent_heatmap": plot_heatmap(t, folder / "absent_heatmap.png"),
            "ablation": plot_ablation(t, folder / "ablation.png"),
            "runtime": plot_runtime(t, folder / "runtime.png")}


def _plt():  # noqa: ANN202 - matplotlib is imported lazily and headless
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _err(r: dict) -> tuple[float, float, float]:
    p = (r["rate"] or 0.0) * 100
    return p, p - r["ci95"][0] * 100, r["ci95"][1] * 100 - p


def plot_distractors(t: dict, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    ks = list(PAPER["distractors"]["pct"])
    ax.plot(ks, [PAPER["distractors"]["pct"][k] for k in ks], "ks--", label="paper: OBEYED + Pi-0 (real robot)")
    for j, row in enumerate(t["distractors"]):
        pts = [(k, *_err(row["k"][k])) for k in ks if row["k"][k]["n"]]
        if pts:
            x, y, lo, hi = (np.array(v, float) for v in zip(*pts, strict=True))
            ax.errorbar(x + 0.08 * (j + 1), y, yerr=[lo, hi], fmt="o-", capsize=3,
                        label=f"ours: {row['policy']} ({row['segmenter']} segmenter)")
    ax.set(xlabel="distractors k", ylabel="success (%)", ylim=(0, 105), xticks=ks,
           title="Success vs distractor count (95 % Wilson CI)")
    ax.legend(fontsize=7, loc="lower left")
    return _save(fig, path)


def plot_heatmap(t: dict, path: Path) -> Path:
    plt = _plt()
    maps = t["heatmap"] or {"(no absent-target episodes)": {}}
    fig, axes = plt.subplots(1, len(maps), figsize=(5.5 * len(maps), 5), squeeze=False)
    for ax, (name, m) in zip(axes[0], maps.items(), strict=True):
        names = sorted(set(m) | {s for row in m.values() for s in row})
        grid = np.full((len(names), len(names)), np.nan)
        for i, req in enumerate(names):
            for j, shown in enumerate(names):
                if shown in m.get(req, {}):
                    picks, n = m[req][shown]
                    grid[i, j] = 100.0 * picks / n
                    ax.text(j, i, f"{grid[i, j]:.0f}\n({n})", ha="center", va="center", fontsize=6)
        if names:
            ax.imshow(grid, vmin=0, vmax=100, cmap="Reds")
        ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
        ax.set_yticks(range(len(names)), names, fontsize=7)
        ax.set(xlabel="shown (on the table)", ylabel="requested", title=f"absent target: pick-up % - {name}")
    return _save(fig, path)


def plot_ablation(t: dict, path: Path) -> Path:
    plt = _plt()
    rows = t["ablation"]
    fig, axes = plt.subplots(1, len(ABLATION_COLUMNS), figsize=(12, 4), sharey=True)
    modes = list(PAPER["ablation"]["pct"])
    for c, (ax, col) in enumerate(zip(axes, ABLATION_COLUMNS, strict=True)):
        x = np.arange(len(modes))
        ax.bar(x - 0.2, [PAPER["ablation"]["pct"][m][c] for m in modes], 0.4, color="0.7", label="paper (Pi-0)")
        ours = {r["mode"]: r["cols"][col] for r in rows if r["cols"][col]["n"]}
        vals = [_err(ours[m]) if m in ours else (np.nan, 0, 0) for m in modes]
        ax.bar(x + 0.2, [v[0] for v in vals], 0.4, yerr=[[v[1] for v in vals], [v[2] for v in vals]], capsize=3,
               label=f"ours ({rows[0]['policy'] if rows else '-'})")
        ax.set_xticks(x, modes, rotation=30, ha="right", fontsize=8)
        ax.set(title=col, ylim=(0, 105))
    axes[0].set_ylabel("success (%)")
    axes[0].legend(fontsize=7)
    fig.suptitle("Grounding ablation")
    return _save(fig, path)


def plot_runtime(t: dict, path: Path) -> Path:
    plt = _plt()
    paper = PAPER["runtime"]["s"]
    labels = ["segmentation", "grounding / VLM call", "geometric", "policy", "cycle"]
    ours = t["runtime"][0] if t["runtime"] else None
    mine = ([ours["stages_ms"]["segmentation"], ours["vlm_ms_per_call"], ours["stages_ms"]["geometric"],
             ours["policy_ms"], ours["cycle_ms"]] if ours else [None] * 5)
    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(labels))
    ax.bar(x - 0.2, [paper["segmentation"], paper["grounding_per_vlm_call"], paper["geometric"], paper["policy"],
                     paper["cycle_parallel"]], 0.4, color="0.7", label="paper (real robot, Qwen3-VL + Pi-0)")
    ax.bar(x + 0.2, [(v or 0.0) / 1e3 for v in mine], 0.4,
           label=f"ours ({ours['policy']}, {ours['vlm_label']})" if ours else "ours (no grounded runs)")
    ax.set_xticks(x, labels, fontsize=8)
    ax.set(ylabel="seconds", title="Runtime per stage (per control cycle; VLM per call)")
    ax.legend(fontsize=7)
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    import io

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=110)
    _plt().close(fig)
    return atomic.write_bytes(path, buf.getvalue())
