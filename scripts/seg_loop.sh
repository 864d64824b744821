#!/usr/bin/env bash
# The correct -> export -> train -> deploy loop, closed and measured on this machine (CPU).
#
#   scripts/seg_loop.sh [STAGE...]      stages: record export train eval ground plot   (default: all, in order)
#
# record : expert sim demos over the SEEN objects (k in {0,1,4,7}, backgrounds none/tablecloth/papers, seeds
#          1000..1502) for training, and held-out sets: other seeds (9000..), UNSEEN objects (9100..) and
#          shifted backgrounds (9200..), each at 320x240, 40 steps per episode, no grounding.
# export : `obeyed export seg --format yolo` (every 4th frame, both views; train/val split by episode).
# train  : `obeyed train seg` on CPU: YOLO11n-seg from the architecture file at 320 px, a time budget of
#          $HOURS hours (ultralytics fits the epoch count to it).
# eval   : class-agnostic and per-class mask mAP50 / mAP50-95 on each held-out export (ultralytics' val).
# ground : `eval grounding` and `sim demo --policy grounded-geometric` at k = 4 (seeds 7000..), yolo:best.pt
#          vs sim (stages ground_sim, ground_yolo), $EPISODES_K4 episodes each.
# plot   : the training curve (docs/seg_loop_curve.png) from ultralytics' results.csv.
#
# Everything it makes goes to $OUT (default /work/artifacts/seg-loop), outside the repository; every long
# step runs under `nice -n 19` and `timeout`. A stage whose output exists is skipped, so a re-run resumes.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/work/artifacts/seg-loop}
HOURS=${HOURS:-0.55}
IMGSZ=${IMGSZ:-320}
EPISODES_K4=${EPISODES_K4:-2}
export PYTHONPATH=$PWD
PY=(nice -n 19 timeout 7200 .venv/bin/python -m obeyed_core.cli)
SIM=(--size 320x240 --max-steps 40 --no-ground)
mkdir -p "$OUT/logs"
BEST=$OUT/runs/cpu/weights/best.pt

record() {  # name scenario k background seed episodes
  local dir=$OUT/episodes/$1
  if ls "$dir"/"$2"-k"$3"-s"$5"-* >/dev/null 2>&1; then return; fi
  "${PY[@]}" sim demo --scenario "$2" --k "$3" --background "$4" --seed "$5" --episodes "$6" "${SIM[@]}" \
    --record "$dir" >>"$OUT/logs/record.log" 2>&1
}

stage_record() {
  record train distractors 0 tablecloth 1000 3
  record train distractors 1 none 1100 3
  record train distractors 4 none 1200 3
  record train distractors 4 papers 1300 3
  record train distractors 7 none 1400 3
  record train distractors 7 tablecloth 1500 3
  record heldout-seen distractors 4 none 9000 3
  record heldout-unseen unseen 4 none 9100 2
  [ -n "$(ls "$OUT/episodes/heldout-background" 2>/dev/null)" ] || "${PY[@]}" sim demo --scenario background \
    --k 0 --seed 9200 --episodes 2 "${SIM[@]}" --record "$OUT/episodes/heldout-background" >>"$OUT/logs/record.log" 2>&1
}

stage_export() {
  [ -f "$OUT/export/train/data.yaml" ] || "${PY[@]}" export seg --episodes "$OUT/episodes/train" \
    --out "$OUT/export/train" --format yolo --every-n 4 --val-fraction 0.17 --seed 0 | tail -1
  for s in seen unseen background; do
    [ -f "$OUT/export/heldout-$s/data.yaml" ] || "${PY[@]}" export seg --episodes "$OUT/episodes/heldout-$s" \
      --out "$OUT/export/heldout-$s" --format yolo --every-n 4 --val-fraction 0 | tail -1
  done
}

stage_train() {
  [ -f "$BEST" ] && return
  local resume=()
  [ -f "$OUT/runs/cpu/weights/last.pt" ] && resume=(--resume)
  "${PY[@]}" train seg --data "$OUT/export/train" --device cpu --imgsz "$IMGSZ" --batch 8 --workers 2 \
    --epochs 60 --hours "$HOURS" --project "$OUT/runs" --name cpu "${resume[@]}" \
    2>>"$OUT/logs/train.log" | tail -1 | tee "$OUT/train.json"
}

stage_eval() {
  .venv/bin/python scripts/seg_loop_eval.py "$BEST" "$OUT" | tail -1 | tee "$OUT/eval.json"
}

ground_one() {  # segmenter tag: eval grounding and a grounded-geometric demo at k = 4, side by side
  local seg=$1 tag=$2
  [ -s "$OUT/ground-$tag.json" ] || "${PY[@]}" eval grounding --scenario distractors --k 4 \
    --episodes "$EPISODES_K4" --seed 7000 --size 320x240 --segmenter "$seg" --crossview geometric \
    --max-steps 60 2>>"$OUT/logs/ground-$tag.log" | tail -1 >"$OUT/ground-$tag.json" &
  [ -s "$OUT/demo-$tag.json" ] || "${PY[@]}" sim demo --scenario distractors --k 4 --episodes "$EPISODES_K4" \
    --seed 7000 --size 320x240 --max-steps 120 --policy grounded-geometric --segmenter "$seg" --crossview geometric \
    2>>"$OUT/logs/demo-$tag.log" | tail -1 >"$OUT/demo-$tag.json" &
  wait
}

stage_ground_sim() { ground_one sim sim; }
stage_ground_yolo() { ground_one "yolo:$BEST" yolo; }
stage_ground() { stage_ground_sim; stage_ground_yolo; tail -n 1 "$OUT"/ground-*.json "$OUT"/demo-*.json; }

stage_plot() {
  .venv/bin/python scripts/seg_loop_eval.py --plot "$OUT/runs/cpu/results.csv" docs/seg_loop_curve.png
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(record export train eval ground plot)
for s in "${stages[@]}"; do
  echo "== $s ($(date -u +%H:%M:%S))" >&2
  "stage_$s"
done
