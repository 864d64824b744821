"""The evaluation report: our rates beside the paper's, 95 % Wilson intervals, plots, and the failure list.

`render_report(DIR)` reads DIR/results.json (written by obeyed_core.eval.paper) and writes report.md,
report.html (self-contained; plots referenced relatively from plots/) and plots/*.png. It can run again at
any time (`obeyed eval report DIR`): results.json is the only input.

Failure links: each failed episode links into the studio's rollout browser as
`STUDIO_URL + "/replay?episode=<recording path>&frame=<i>"` (the recording path relative to DIR): the
studio's web app opens the recording at that frame in its camera and 3D views and redirects to the studio
page. The report also prints the path and the frame, so an episode can be opened by hand too.

Why one module of ~400 lines: the tables and the two pages (markdown, HTML) rendered from them share one
row format each; the plots (obeyed_core.eval.plots) and the paper's figures (obeyed_core.eval.published)
are modules of their own.
"""

from __future__ import annotations

import html
import json
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from obeyed_core import atomic
from obeyed_core.episode.runner import wilson_interval
from obeyed_core.eval.plots import render_plots
from obeyed_core.eval.published import ABLATION_COLUMNS, PAPER

STUDIO_URL = "http://127.0.0.1:8081"  # the studio's web app (`obeyed studio`: the viser port + 1)

#: Our stages that make up each of the paper's runtime rows.
RUNTIME_STAGES: dict[str, tuple[str, ...]] = {
    "segmentation": ("segment",),
    "geometric": ("depth", "depth_wait", "colorize_mask"),
    "tracking + gate": ("track", "gate"),
    "cross-view matching": ("crossview",),
    "policy input resize": ("policy_resize",),
}


# --- aggregation -------------------------------------------------------------------------------------------
def _rate(eps: list[dict]) -> dict[str, Any]:
    n, s = len(eps), sum(bool(e["success"]) for e in eps)
    lo, hi = wilson_interval(s, n)
    return {"n": n, "successes": s, "rate": s / n if n else None, "ci95": [lo, hi]}


def summarize_cells(episodes: Iterable[dict]) -> list[dict]:
    """One row per cell: its description, episodes, successes, rate and 95 % Wilson interval."""
    by: dict[str, list[dict]] = defaultdict(list)
    for e in episodes:
        by[e["cell_id"]].append(e)
    return [{"cell_id": k, "cell": v[0]["cell"], **_rate(v)} for k, v in by.items()]


def _select(eps: list[dict], *, scenario_key: str | None = None, mode: str | None = None) -> list[dict]:
    return [e for e in eps if (scenario_key is None or e["cell"]["scenario_key"] == scenario_key)
            and (mode is None or e["cell"]["mode"] == mode)]


def _groups(eps: list[dict]) -> list[tuple[str, str]]:
    """(policy, segmenter) pairs of the policy cells, in first-seen order."""
    seen: dict[tuple[str, str], None] = {}
    for e in eps:
        if e["cell"]["kind"] == "policy":
            seen[(e["cell"]["policy"], e["cell"]["segmenter"])] = None
    return list(seen)


def build_tables(doc: dict) -> dict[str, Any]:
    """Every table of the report, as plain data (the studio reads this too)."""
    eps = doc["episodes"]
    pol = [e for e in eps if e["cell"]["kind"] == "policy"]
    full = [e for e in pol if e["cell"]["mode"] == "full"]
    t: dict[str, Any] = {"distractors": [], "absent": [], "spatial": [], "unseen": [], "background": []}
    for policy, seg in _groups(full):
        mine = [e for e in full if e["cell"]["policy"] == policy and e["cell"]["segmenter"] == seg]
        row = {"policy": policy, "segmenter": seg}
        t["distractors"].append({**row, "k": {k: _rate(_select(mine, scenario_key=f"distractors-k{k}"))
                                              for k in PAPER["distractors"]["pct"]}})
        absent = [e for e in mine if e["cell"]["scenario"]["protocol"] == "absent"]
        t["absent"].append({**row, "all": _rate(absent), "per_object": {
            o: _rate([e for e in absent if e["cell"]["scenario"]["absent_object"] == o])
            for o in dict.fromkeys(e["cell"]["scenario"]["absent_object"] for e in absent)}})
        spatial = [e for e in mine if e["cell"]["scenario"]["protocol"] == "spatial"
                   and e["cell"]["scenario"]["spatial"]]
        t["spatial"].append({**row, "all": _rate(spatial), "per_word": {
            w: _rate([e for e in spatial if e["cell"]["scenario"]["spatial"] == w]) for w in ("left", "middle", "right")}})
        t["unseen"].append({**row, "k4": _rate(_select(mine, scenario_key="unseen-k4"))})
        bgs = [e for e in mine if e["cell"]["scenario"]["protocol"] == "background"]
        t["background"].append({**row, "per_background": {
            b: _rate([e for e in bgs if e["cell"]["scenario"]["background"] == b])
            for b in dict.fromkeys(e["cell"]["scenario"]["background"] for e in bgs)}})
    t["heatmap"] = absent_heatmap(full)
    t["ablation"] = _ablation(pol)
    t["grounding"] = _grounding([e for e in eps if e["cell"]["kind"] == "grounding"])
    t["runtime"] = runtime_table(pol)
    t["failures"] = failures(eps)
    return t


def absent_heatmap(eps: list[dict]) -> dict[str, Any]:
    """Pick-up rate per (requested, shown) object pair over absent-target episodes, per policy."""
    out: dict[str, Any] = {}
    for e in eps:
        sc = e["scenario"]
        if sc["protocol"] != "absent":
            continue
        key = f"{e['cell']['policy']} / {e['cell']['segmenter']}"
        shown = sc["placements"][0]["name"] if sc["placements"] else "?"
        cell = out.setdefault(key, {}).setdefault(sc["queried"], {}).setdefault(shown, [0, 0])
        cell[0] += int(not e["success"])  # a pick-up (or no abstention) is a failure here
        cell[1] += 1
    return out


def _ablation(pol: list[dict]) -> list[dict]:
    rows = []
    for policy in dict.fromkeys(e["cell"]["policy"] for e in pol if e["cell"]["policy"] != "expert"):
        mine = [e for e in pol if e["cell"]["policy"] == policy]
        for mode, paper in PAPER["ablation"]["pct"].items():
            cols = {c: _rate(_select(mine, mode=mode, scenario_key=c)) for c in ABLATION_COLUMNS}
            if any(v["n"] for v in cols.values()):
                rows.append({"policy": policy, "mode": mode, "cols": cols, "paper": list(paper)})
    return rows


def _grounding(eps: list[dict]) -> list[dict]:
    rows = []
    for mode in PAPER["ablation"]["pct"]:
        cols = {}
        for c in ABLATION_COLUMNS:
            sel = _select(eps, mode=mode, scenario_key=c)
            if not sel:
                continue
            ious = [e["grounding"]["wrist_iou_median"] for e in sel if e["grounding"]["wrist_iou_median"] is not None]
            cols[c] = {**_rate(sel), "wrist_iou_median": float(np.median(ious)) if ious else None,
                       "vlm_calls_mean": float(np.mean([e["grounding"]["vlm_calls"] for e in sel]))}
        if cols:
            rows.append({"mode": mode, "cols": cols})
    return rows


def _mean(xs: list[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return float(np.mean(vals)) if vals else None


def runtime_table(pol: list[dict]) -> list[dict]:
    """Per grounded policy: our per-stage ms (mean per cycle), VLM calls and ms per call, cycle and rollout."""
    rows = []
    for policy in dict.fromkeys(e["cell"]["policy"] for e in pol if e["cell"]["policy"] != "expert"):
        full = [e for e in pol if e["cell"]["policy"] == policy and e["cell"]["mode"] == "full"]
        raw = [e for e in pol if e["cell"]["policy"] == policy and e["cell"]["mode"] == "none"]
        if not full:
            continue
        rt = [e["runtime"] for e in full]
        # The expert runs the same planner on ground truth: the same rollouts with no perception at all.
        pairs = {(e["cell"]["scenario_key"], e["seed"]) for e in full}
        expert = [e["runtime"]["rollout_s"] for e in pol if e["cell"]["policy"] == "expert"
                  and (e["cell"]["scenario_key"], e["seed"]) in pairs]
        stages = {name: _mean([sum(r["stages_ms"].get(s, 0.0) for s in ss) for r in rt])
                  for name, ss in RUNTIME_STAGES.items()}
        rows.append({
            "policy": policy, "episodes": len(full), "vlm_label": rt[0].get("vlm_label", ""), "stages_ms": stages,
            "vlm_calls_per_episode": _mean([r["vlm_calls"] for r in rt]),
            "vlm_ms_per_call": _mean([r["vlm_ms_per_call"] for r in rt if r["vlm_calls"]]),
            "grounding_ms": _mean([r["grounding_ms_median"] for r in rt]),
            "policy_ms": _mean([r["policy_ms_median"] for r in rt]),
            "cycle_ms": _mean([r["cycle_ms_median"] for r in rt]),
            "rollout_s": _mean([r["rollout_s"] for r in rt]), "steps": _mean([r["cycles"] for r in rt]),
            "raw_rollout_s": _mean([e["runtime"]["rollout_s"] for e in raw]) if raw else None,
            "grounding_s_per_rollout": _mean([r.get("grounding_s_total") for r in rt]),
            "expert_rollout_s": _mean(expert), "expert_episodes": len(expert),
            "raw_episodes": len(raw), "raw_successes": sum(bool(e["success"]) for e in raw),
            "raw_abstained": sum(bool(e["abstained"]) for e in raw)})
    return rows


def failures(eps: list[dict]) -> list[dict]:
    out = []
    for e in eps:
        if e["success"]:
            continue
        frame = int(e.get("failure_frame") or 0)
        out.append({"cell_id": e["cell_id"], "episode": e["episode"], "seed": e["seed"],
                    "instruction": e["scenario"]["instruction"], "reason": e["reason"],
                    "recording": e["recording"], "frame": frame, "url": studio_link(e["recording"], frame)})
    return out


def studio_link(recording: str, frame: int) -> str:
    return f"{STUDIO_URL}/replay?episode={quote(recording)}&frame={int(frame)}"


# --- the page ----------------------------------------------------------------------------------------------
def _pct(r: dict | None) -> str:
    if not r or not r["n"]:
        return "-"
    return f"{100 * r['rate']:.1f} % [{100 * r['ci95'][0]:.0f}, {100 * r['ci95'][1]:.0f}] ({r['successes']}/{r['n']})"


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f} ms"


def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f} s"


def _who(row: dict) -> str:
    return f"{row['policy']} / {row['segmenter']}"


def sections(doc: dict, t: dict) -> list[dict]:
    """The report as sections of (title, source note, header, rows, plot), rendered to markdown and HTML."""
    P = PAPER
    s = [{"title": "Distractor objects", "source": P["distractors"]["source"], "plot": "plots/distractors.png",
          "header": ["policy / segmenter", *(f"k = {k}" for k in P["distractors"]["pct"])],
          "rows": [["paper (OBEYED + Pi-0)", *(f"{v} %" for v in P["distractors"]["pct"].values())]]
          + [[_who(r), *(_pct(r["k"][k]) for k in P["distractors"]["pct"])] for r in t["distractors"]]}]
    s.append({"title": "Absent-target rejection", "source": P["absent"]["source"], "plot": "plots/absent_heatmap.png",
              "header": ["policy / segmenter", "rejection (all)", *(o for r in t["absent"][:1] for o in r["per_object"])],
              "rows": [["paper (OBEYED + Pi-0)", f"~{P['absent']['pct']} %"]]
              + [[_who(r), _pct(r["all"]), *(_pct(v) for v in r["per_object"].values())] for r in t["absent"]]})
    s.append({"title": "Spatial references", "source": P["spatial"]["source"],
              "header": ["policy / segmenter", "all", "left", "middle", "right"],
              "rows": [["paper (OBEYED + Pi-0)", f"~{P['spatial']['pct']} %"]]
              + [[_who(r), _pct(r["all"]), *(_pct(r["per_word"][w]) for w in ("left", "middle", "right"))]
                 for r in t["spatial"]]})
    s.append({"title": "Unseen objects (one unseen target, four unseen distractors)", "source": P["unseen"]["source"],
              "header": ["policy / segmenter", "success"],
              "rows": [["paper (OBEYED + Pi-0)", f"{P['unseen']['pct']} %"]] + [[_who(r), _pct(r["k4"])] for r in t["unseen"]]})
    bgs = list(dict.fromkeys(b for r in t["background"] for b in r["per_background"]))
    s.append({"title": "Background shifts", "source": P["background"]["source"],
              "header": ["policy / segmenter", *bgs],
              "rows": [["paper (OBEYED + Pi-0)", *(f">= {P['background']['pct']} %" for _ in bgs)]]
              + [[_who(r), *(_pct(r["per_background"].get(b)) for b in bgs)] for r in t["background"]]})
    s.append({"title": "Ablation: policy success per grounding mode", "source": P["ablation"]["source"],
              "plot": "plots/ablation.png", "note": ABLATION_NOTE,
              "header": ["policy", "mode", *(f"{c} (ours)" for c in ABLATION_COLUMNS), *(f"{c} (paper)" for c in ABLATION_COLUMNS)],
              "rows": [[r["policy"], r["mode"], *(_pct(r["cols"][c]) for c in ABLATION_COLUMNS),
                        *(f"{v} %" for v in r["paper"])] for r in t["ablation"]]})
    s.append({"title": "Ablation: grounding quality per mode (the scripted expert acts, the grounder watches)",
              "source": "ours only: base-view target selection IoU >= 0.5 with ground truth (absent: rejection), "
                        "median wrist-view target IoU",
              "header": ["mode", *ABLATION_COLUMNS],
              "rows": [[r["mode"], *(f"{_pct(r['cols'].get(c))}; wrist IoU "
                                     f"{r['cols'][c]['wrist_iou_median'] if c in r['cols'] and r['cols'][c]['wrist_iou_median'] is not None else '-'}"
                                     if c in r["cols"] else "-" for c in ABLATION_COLUMNS)] for r in t["grounding"]]})
    s.append(_runtime_section(t))
    return s


ABLATION_NOTE = ("grounded-geometric reads metric depth back from the colorized view. In the RGB-only modes its "
                 "grounded views are masked RGB, so the depth it decodes from the colormap is meaningless, and in "
                 "mode none it gets no task objects and abstains: those rows measure the policy's input contract, "
                 "not the grounding. They mean what the paper's rows mean only with a VLA trained on those views "
                 "(--policy openpi:HOST:PORT).")


def _runtime_section(t: dict) -> dict:
    P = PAPER["runtime"]["s"]
    rows = [["paper (Qwen3-VL + Pi-0, real robot)", f"{P['segmentation'] * 1e3:.0f} ms",
             f"{P['grounding_per_vlm_call'] * 1e3:.0f} ms", f"{P['geometric'] * 1e3:.0f} ms", "-", "-",
             f"{P['policy'] * 1e3:.0f} ms", f"{P['cycle_sequential'] * 1e3:.0f} / {P['cycle_parallel'] * 1e3:.0f} ms",
             f"{PAPER['rollout']['s']['grounded']} s vs {PAPER['rollout']['s']['raw_policy']} s raw"]]
    for r in t["runtime"]:
        st = r["stages_ms"]
        raw = ("-" if r["raw_rollout_s"] is None else
               f"{r['raw_rollout_s']:.2f} s raw ({r['raw_episodes']} ep, {r['raw_abstained']} abstained)")
        rows.append([f"{r['policy']} ({r['vlm_label']}, {r['vlm_calls_per_episode'] or 0:.1f} calls/episode)",
                     _ms(st["segmentation"]), _ms(r["vlm_ms_per_call"] or 0.0), _ms(st["geometric"]),
                     _ms(st["cross-view matching"]), _ms(st["tracking + gate"]), _ms(r["policy_ms"]),
                     _ms(r["cycle_ms"]), f"{r['rollout_s']:.2f} s ({r['steps']:.0f} steps) vs {raw}",
                     _s(r.get("grounding_s_per_rollout")),
                     f"{_s(r['expert_rollout_s'])} ({r['expert_episodes']} ep)" if r["expert_episodes"] else "-"])
    return {"title": "Runtime", "source": f"{PAPER['runtime']['source']}; {PAPER['rollout']['source']}",
            "plot": "plots/runtime.png", "note": RUNTIME_NOTE,
            "header": ["", "segmentation", "grounding / VLM call", "geometric (depth + colorize)", "cross-view",
                       "tracking + gate", "policy", "cycle", "rollout (grounded vs no grounding)",
                       "grounding time per rollout", "expert rollout, same scenes"], "rows": rows}


RUNTIME_NOTE = ("Ours: mean ms per control cycle over grounded-policy episodes in mode full, parallel depth. "
                "The sim oracle answers from ground truth (no model inference): its time per call is the prompt "
                "drawing and parsing only; a real endpoint's latency shows here with --vlm openai:…. Cycle = "
                "grounding + policy (sim rendering and physics excluded); rollout = wall time of the episode, "
                "rendering and physics included. The no-grounding rollout is the same policy in mode none: a "
                "policy that needs grounded views to act (grounded-geometric) abstains there at once; the "
                "expert column is the same planner on ground truth over the same scenes and seeds, i.e. the "
                "rollout with no perception at all.")


def _pad(row: list, header: list) -> list:
    return list(row) + ["-"] * (len(header) - len(row))


def render_markdown(doc: dict, t: dict) -> str:
    lines = [f"# OBEYED evaluation report ({doc['created']})", "", _header_text(doc), ""]
    for sec in sections(doc, t):
        lines += [f"## {sec['title']}", "", f"*Paper: {sec['source']}*", ""]
        if sec.get("note"):
            lines += [sec["note"], ""]
        lines += ["| " + " | ".join(sec["header"]) + " |", "|" + "---|" * len(sec["header"])]
        lines += ["| " + " | ".join(str(c) for c in _pad(row, sec["header"])) + " |" for row in sec["rows"]]
        if sec.get("plot"):
            lines += ["", f"![{sec['title']}]({sec['plot']})"]
        lines.append("")
    lines += ["## Failures", "", f"Open in the studio's rollout browser: `{STUDIO_URL}/replay?episode=<recording>&frame=<i>` "
              "(recording paths are relative to this folder: run `obeyed studio` here).", ""]
    lines += [f"- `{f['cell_id']}` #{f['episode']} seed {f['seed']}: {f['reason']} - `{f['recording']}` frame "
              f"{f['frame']} ([open]({f['url']}))" for f in t["failures"]] or ["none"]
    return "\n".join(lines) + "\n"


def _header_text(doc: dict) -> str:
    c, m = doc["config"], doc["machine"]
    vers = ", ".join(f"{k} {v}" for k, v in doc["versions"].items())
    return (f"VLM: **{doc['vlm_label']}**; policies: {', '.join(c['policies'])}; segmenters: "
            f"{', '.join(c['segmenters'])}; camera size {c['size']}; {c['episodes']} episodes per cell, base seed "
            f"{c['base_seed']}; max steps {c['max_steps']}; {len(doc['episodes'])} of {doc['planned_episodes']} "
            f"planned episodes done. Machine: {m['cpu_count']} CPUs, {m['platform']}. Versions: {vers}. "
            "Intervals are 95 % Wilson score intervals.")


def render_html(doc: dict, t: dict) -> str:
    e = html.escape
    body = [f"<h1>OBEYED evaluation report ({e(doc['created'])})</h1>", f"<p>{e(_header_text(doc))}</p>"]
    for sec in sections(doc, t):
        body += [f"<h2>{e(sec['title'])}</h2>", f"<p class='src'>Paper: {e(sec['source'])}</p>"]
        if sec.get("note"):
            body.append(f"<p class='note'>{e(sec['note'])}</p>")
        body.append("<table><tr>" + "".join(f"<th>{e(str(h))}</th>" for h in sec["header"]) + "</tr>")
        body += ["<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in _pad(row, sec["header"])) + "</tr>"
                 for row in sec["rows"]]
        body.append("</table>")
        if sec.get("plot"):
            body.append(f"<img src='{e(sec['plot'])}' alt='{e(sec['title'])}'>")
    body += ["<h2>Failures</h2>", f"<p>Links open the studio's rollout browser ({e(STUDIO_URL)}) at the frame where "
             "the episode went wrong; the recording path (relative to this folder) and frame are shown too.</p><ul>"]
    body += [f"<li><code>{e(f['cell_id'])}</code> #{f['episode']} seed {f['seed']}: {e(f['reason'])} - "
             f"<code>{e(f['recording'])}</code> frame {f['frame']} <a href='{e(f['url'])}'>open</a></li>"
             for f in t["failures"]] or ["<li>none</li>"]
    body.append("</ul>")
    style = ("body{font-family:sans-serif;margin:2em;max-width:1400px}table{border-collapse:collapse;margin:.5em 0}"
             "td,th{border:1px solid #bbb;padding:3px 6px;font-size:13px}th{background:#eee}"
             ".src{color:#555;font-style:italic}.note{color:#733}img{max-width:100%;margin:.5em 0}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>OBEYED evaluation report</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")


def render_report(out_dir: str | Path) -> dict[str, Path]:
    """Render report.md, report.html and plots/*.png from out_dir/results.json."""
    out = Path(out_dir)
    src = out / "results.json"
    if not src.is_file():
        raise FileNotFoundError(f"{src} not found; run `obeyed eval paper --out {out}` first")
    doc = load_results(src)
    t = build_tables(doc)
    plots = render_plots(t, out / "plots")
    md = atomic.write_bytes(out / "report.md", render_markdown(doc, t).encode())
    page = atomic.write_bytes(out / "report.html", render_html(doc, t).encode())
    return {"markdown": md, "html": page, **plots}


def load_results(path: Path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except ValueError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); re-run `obeyed eval paper` to rewrite it") from None
    if not isinstance(doc, dict) or not str(doc.get("schema", "")).startswith("obeyed-paper-eval/"):
        raise ValueError(f"{path}: not an `obeyed eval paper` results file (schema {doc.get('schema')!r})")
    return doc


# --- for the studio's Evaluation tab -------------------------------------------------------------------------
def list_reports(folder: str | Path) -> list[dict]:
    """Every evaluation folder under `folder` (itself included): path, created, episodes, has a page."""
    root = Path(folder)
    if not root.is_dir():
        raise NotADirectoryError(f"{root} is not a folder")
    out = []
    for res in sorted(root.rglob("results.json")):
        try:
            doc = load_results(res)
        except (ValueError, OSError):
            continue
        out.append({"path": res.parent, "name": str(res.parent.relative_to(root)) or ".",
                    "created": doc.get("created", ""), "episodes": len(doc.get("episodes", [])),
                    "planned": doc.get("planned_episodes"), "vlm": doc.get("vlm_label", ""),
                    "html": (res.parent / "report.html").is_file()})
    return out


def load_report(path: str | Path) -> dict:
    """One report as a summary dict: header, headline rates, failures with recording paths, plot paths."""
    d = Path(path)
    doc = load_results(d / "results.json")
    t = build_tables(doc)
    headline = {_who(r): {f"k={k}": r["k"][k] for k in r["k"]} for r in t["distractors"]}
    for r in t["absent"]:
        headline.setdefault(_who(r), {})["absent"] = r["all"]
    for r in t["spatial"]:
        headline.setdefault(_who(r), {})["spatial"] = r["all"]
    return {"path": d, "header": _header_text(doc), "created": doc["created"], "vlm": doc["vlm_label"],
            "headline": headline, "tables": t, "sections": sections(doc, t),
            "failures": [{**f, "recording_path": d / f["recording"]} for f in t["failures"]],
            "plots": sorted((d / "plots").glob("*.png")) if (d / "plots").is_dir() else []}
