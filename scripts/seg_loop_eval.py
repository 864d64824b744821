"""Helper of scripts/seg_loop.sh (not a library module).

  seg_loop_eval.py --table OUT              the README's tables (markdown, stdout) from the JSON lines the loop
                                            wrote under OUT: eval-<set>-<segmenter>.json (`obeyed eval
                                            segmentation`), ground-<segmenter>.json (`eval grounding`) and
                                            demo-<segmenter>.json (`sim demo --policy grounded-geometric`).
  seg_loop_eval.py --plot results.csv PNG   the training curve (losses and val mask mAP per epoch).

The "both views" AP50 pools the two views' COCO files (written by `eval segmentation --coco-out`) into one
COCO evaluation with the project's own `coco_mask_ap`, so a frame of either view counts once.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

SEGMENTERS = ("sim", "tabletop", "yolo")  # a tag is one of these, then optionally "-" and which weights


def _tag_order(tag: str) -> tuple[int, str]:
    return SEGMENTERS.index(tag.split("-")[0]), tag


def _tags(out: Path, prefix: str) -> list[str]:
    """The segmenter tags that have a `<prefix>-<tag>.json` under out, in table order."""
    found = {p.stem.split("-", 1)[1] for p in out.glob(f"{prefix}-*.json")}
    return sorted((t for t in found if t.split("-")[0] in SEGMENTERS), key=_tag_order)


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() and path.stat().st_size else None


def pooled_ap(coco_dir: Path) -> dict[str, Any]:
    """Class-agnostic COCO mask AP / AP50 over both views' files in `coco_dir`, as one image set."""
    from obeyed_core.eval.segmentation import coco_mask_ap

    images: list[dict[str, Any]] = []
    gts: list[dict[str, Any]] = []
    dts: list[dict[str, Any]] = []
    categories: list[dict[str, Any]] = []
    for gt_file in sorted(coco_dir.glob("*_ground_truth.json")):
        doc = json.loads(gt_file.read_text())
        results = json.loads(gt_file.with_name(gt_file.name.replace("_ground_truth", "_results")).read_text())
        categories = doc["categories"]
        offset = len(images)
        images += [{**im, "id": im["id"] + offset} for im in doc["images"]]
        gts += [{**a, "id": len(gts) + k + 1, "image_id": a["image_id"] + offset}
                for k, a in enumerate(doc["annotations"])]
        dts += [{**d, "image_id": d["image_id"] + offset} for d in results]
    return coco_mask_ap({"images": images, "annotations": gts, "categories": categories}, dts)


def _f(x: Any, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def seg_table(out: Path) -> list[str]:
    rows = ["| held-out set | segmenter | frames (per view) | mask AP50 both views | AP50 base | AP50 wrist "
            "| AP base / wrist | AP50 object base / wrist | ms/frame base |",
            "|---|---|---|---|---|---|---|---|---|"]
    for path in sorted(out.glob("eval-*-*.json"), key=lambda p: (p.stem.split("-")[1],
                                                                 _tag_order(p.stem.split("-", 2)[2]))):
        _, held_out, seg = path.stem.split("-", 2)
        s = _load(path)
        if s is None:
            continue
        b, w = s["views"].get("base", {}), s["views"].get("wrist", {})
        both = pooled_ap(out / "coco" / f"{held_out}-{seg}")
        rows.append(f"| {held_out} | {seg} | {b.get('frames')} | {_f(both['ap50'])} | {_f(b.get('ap50'))} | "
                    f"{_f(w.get('ap50'))} | {_f(b.get('ap'))} / {_f(w.get('ap'))} | "
                    f"{_f(b.get('ap50_object'))} / {_f(w.get('ap50_object'))} | "
                    f"{_f(b.get('ms_per_frame_median'), 0)} |")
    return rows


def ground_table(out: Path) -> list[str]:
    rows = ["| segmenter | base target accuracy | base target IoU (median) | wrist target IoU (median) "
            "| wrist frames IoU >= 0.8 | grounded-geometric successes |",
            "|---|---|---|---|---|---|"]
    for seg in sorted(set(_tags(out, "ground")) | set(_tags(out, "demo")), key=_tag_order):
        g, d = _load(out / f"ground-{seg}.json"), _load(out / f"demo-{seg}.json")
        if g is None and d is None:
            continue
        g = g or {}
        demo = f"{d['successes']}/{d['episodes']}" if d else "-"
        rows.append(f"| {seg} | {_f(g.get('base_target_accuracy'), 2)} ({g.get('episodes', '-')} ep) | "
                    f"{_f(g.get('base_target_iou_median'))} | {_f(g.get('wrist_target_iou_median'))} | "
                    f"{_f(g.get('wrist_frames_iou_ge_0_8'), 2)} of {g.get('wrist_frames_evaluated', '-')} | "
                    f"{demo} |")
    return rows


def plot(results_csv: Path, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from obeyed_core.train import read_results_csv

    rows = read_results_csv(results_csv.parent)
    if not rows:
        raise SystemExit(f"seg_loop_eval: {results_csv} has no epochs yet")
    ep = [r["epoch"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    for k in ("train/box_loss", "train/seg_loss", "train/cls_loss", "val/seg_loss"):
        if k in rows[0]:
            a.plot(ep, [r[k] for r in rows], marker=".", label=k)
    a.set_xlabel("epoch")
    a.set_title("losses")
    a.legend()
    for k in ("metrics/mAP50(M)", "metrics/mAP50-95(M)", "metrics/mAP50(B)"):
        if k in rows[0]:
            b.plot(ep, [r[k] for r in rows], marker="o", label=k)
    b.set_xlabel("epoch")
    b.set_ylim(0, 1)
    b.set_title("val split of the training export (ultralytics)")
    b.legend()
    hours = rows[-1].get("time", 0.0) / 3600
    fig.suptitle(f"YOLO11n-seg from random init on sim demos, CPU, 320 px: {len(rows)} epochs in {hours:.2f} h")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=90)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--plot"] and len(argv) == 3:
        plot(Path(argv[1]), Path(argv[2]))
        return 0
    if argv[:1] == ["--table"] and len(argv) == 2:
        out = Path(argv[1])
        print("\n".join([*seg_table(out), "", *ground_table(out)]))
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
