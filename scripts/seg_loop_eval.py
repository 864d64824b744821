"""Helper of scripts/seg_loop.sh (not a library module).

  seg_loop_eval.py BEST.pt OUT         mask mAP50 / mAP50-95 of BEST.pt on each held-out export under OUT/export,
                                       class-agnostic (single_cls) and per class, with ultralytics' own val;
                                       prints a table on stderr and one JSON line on stdout.
  seg_loop_eval.py --plot results.csv PNG   the training curve (losses and val mask mAP per epoch).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import yaml

HELD_OUT = ("seen", "unseen", "background")


def _val_yaml(export: Path) -> Path:
    """A data.yaml whose val split is the whole held-out export (exported with --val-fraction 0)."""
    data = yaml.safe_load((export / "data.yaml").read_text())
    data["path"] = str(export.resolve())
    data["val"] = data["train"]
    out = export / "heldout.yaml"
    out.write_text(yaml.safe_dump(data))
    return out


def evaluate(best: Path, out: Path) -> dict:
    from obeyed_core.extras import import_ultralytics
    from obeyed_core.train import progress_on_stderr

    ul = import_ultralytics("seg_loop_eval")
    rows = {}
    for name in HELD_OUT:
        export = out / "export" / f"heldout-{name}"
        if not (export / "data.yaml").is_file():
            continue
        data = str(_val_yaml(export))
        row: dict = {"images": len(list((export / "images" / "train").iterdir()))}
        with progress_on_stderr():
            agn = ul.YOLO(str(best)).val(data=data, single_cls=True, batch=8, workers=0, plots=False,
                                         device="cpu", project=str(out / "val"), name=f"{name}-agnostic",
                                         exist_ok=True)
            per = ul.YOLO(str(best)).val(data=data, batch=8, workers=0, plots=False, device="cpu",
                                         project=str(out / "val"), name=name, exist_ok=True)
        row["mask_AP50_agnostic"] = float(agn.seg.map50)
        row["mask_AP50_95_agnostic"] = float(agn.seg.map)
        names = per.names
        for i, c in enumerate(per.seg.ap_class_index):
            row[f"mask_AP50_{names[int(c)]}"] = float(per.seg.ap50[i])
        rows[name] = row
    return rows


def print_table(rows: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    cols = sorted({k for r in rows.values() for k in r})
    t = Table(title="YOLO11n-seg trained here, held-out mask AP (ultralytics val)")
    t.add_column("held-out set")
    for c in cols:
        t.add_column(c)
    for name, r in rows.items():
        t.add_row(name, *[f"{r[c]:.3f}" if isinstance(r.get(c), float) else str(r.get(c, "")) for c in cols])
    Console(stderr=True).print(t)


def plot(results_csv: Path, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from obeyed_core.train import read_results_csv

    rows = read_results_csv(results_csv.parent)
    ep = [r["epoch"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    for k in ("train/box_loss", "train/seg_loss", "train/cls_loss", "val/seg_loss"):
        if rows and k in rows[0]:
            a.plot(ep, [r[k] for r in rows], label=k)
    a.set_xlabel("epoch")
    a.set_title("losses")
    a.legend()
    for k in ("metrics/mAP50(M)", "metrics/mAP50-95(M)", "metrics/mAP50(B)"):
        if rows and k in rows[0]:
            b.plot(ep, [r[k] for r in rows], marker="o", label=k)
    b.set_xlabel("epoch")
    b.set_ylim(0, 1)
    b.set_title("val split of the training export")
    b.legend()
    fig.suptitle("YOLO11n-seg from scratch on sim demos, CPU, 320 px")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=90)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--plot"]:
        plot(Path(argv[1]), Path(argv[2]))
        return 0
    rows = evaluate(Path(argv[0]), Path(argv[1]))
    print_table(rows)
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
