#!/usr/bin/env bash
# The correct -> export -> train -> deploy loop, closed and measured on this machine (CPU).
#
#   scripts/seg_loop.sh [STAGE...]    default: record export train record_heldout eval ground plot table
#
# record         : 9 expert sim demos over the SEEN objects at 320x240, 40 steps, no grounding: k = 0 on a
#                  tablecloth (seeds 1000..), k = 4 plain (1200..), k = 7 on a tablecloth (1500..), three each,
#                  three recorders at a time.
# export         : `obeyed export seg --format yolo`, every 2nd frame, both views; train / val split by episode.
# record_full    : 6 whole pick-and-place demos (150 steps: grasp, lift, release) into the same training folder;
# export_full    : all of them, every 3rd frame; finetune: the cpu run's last.pt trained on it ($FT_HOURS h, runs/ft;
#                  deploy it with RUN=ft).
# train          : `obeyed train seg` on CPU under nice $TRAIN_NICE: YOLO11n-seg from the architecture file
#                  (random init) at $IMGSZ px, batch 8 with a step per batch, AdamW lr0 0.002, images cached in
#                  RAM, the paper's augmentation, a $HOURS h time budget (ultralytics fits the epochs to it).
# record_heldout : the held-out sets $HELD_OUT: seen = other seeds (9000..) of the seen objects at k=4,
#                  seen2 = a second draw of them (9050..), unseen = the UNSEEN objects (9100..),
#                  background = the two backgrounds training never saw, backdrop (9200..) and papers (9210..).
# eval           : `obeyed eval segmentation --episodes-dir` (pycocotools COCO mask AP, per view, class-agnostic
#                  and per class) on each held-out set, every $EVAL_EVERY-th frame: sim and tabletop
#                  (eval_ref), then the trained model (eval_yolo): $WEIGHTS.pt, tagged yolo-$WEIGHTS.
# ground         : `eval grounding` and `sim demo --policy grounded-geometric` at k = 4 (seeds 7000..),
#                  $EPISODES_K4 episodes each, with sim and tabletop (ground_ref = ground_sim ground_tabletop)
#                  and the trained model (ground_yolo).
# plot           : the training curve docs/seg_loop_curve.png from ultralytics' results.csv.
# table          : the markdown tables of the README from the JSON lines above.
#
# Everything it makes goes to $OUT (default /work/artifacts/seg-loop), outside the repository; every step runs
# under nice ($NICE) and `timeout`. A step whose output exists is skipped, so a re-run resumes.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/work/artifacts/seg-loop}
HOURS=${HOURS:-0.83}
IMGSZ=${IMGSZ:-320}
EPISODES_K4=${EPISODES_K4:-2}
EVAL_EVERY=${EVAL_EVERY:-4}   # `eval segmentation` takes every n-th frame of each held-out episode
HELD_OUT=${HELD_OUT:-seen unseen}  # held-out episode sets to evaluate on (also: background)
export PYTHONPATH=$PWD
NICE=${NICE:-10}          # the machine is shared: every step runs under nice (training: $TRAIN_NICE)
TRAIN_NICE=${TRAIN_NICE:-5}
PY=(nice -n "$NICE" timeout 7200 .venv/bin/python -m obeyed_core.cli)
SIM=(--size 320x240 --no-ground)
mkdir -p "$OUT/logs"
# Which checkpoint is deployed: `last` (the end of the learning-rate schedule) by default. ultralytics' best.pt
# is chosen on the export's val split, which here is one episode (40 images): on the held-out seen scenes the
# checkpoint it chose had lost the wrist view's gripper (robot_arm AP50 0.04 against 0.80 for last.pt).
WEIGHTS=${WEIGHTS:-last}
RUN=${RUN:-cpu}           # which training run is deployed: cpu (train) or ft (finetune)
YOLO=yolo:$OUT/runs/$RUN/weights/$WEIGHTS.pt
TAG=yolo-$([ "$RUN" = cpu ] || echo "$RUN-")$WEIGHTS
FT_HOURS=${FT_HOURS:-0.5}

record() {  # name scenario k background seed episodes [max steps, default 40: the approach only]
  local dir=$OUT/episodes/$1
  if ls "$dir"/"$2"-k"$3"-s"$5"-*.mcap >/dev/null 2>&1; then return; fi  # a left-over .part is redone
  "${PY[@]}" sim demo --scenario "$2" --k "$3" --background "$4" --seed "$5" --episodes "$6" "${SIM[@]}" \
    --max-steps "${7:-40}" --record "$dir" >>"$OUT/logs/record.log" 2>&1
}

stage_record() {  # three recorders at a time: each pays ~2 min of start-up on this machine, then ~70 s/episode
  record train distractors 0 tablecloth 1000 3 &
  record train distractors 4 none 1200 3 &
  record train distractors 7 tablecloth 1500 3 &
  wait
}

stage_record_full() {  # whole pick-and-place demos, so the wrist view's grasp, lift and release are in the data
  record train distractors 0 tablecloth 1100 2 150 &
  record train distractors 4 none 1300 2 150 &
  record train distractors 7 tablecloth 1600 2 150 &
  wait
}

stage_record_heldout() {  # other seeds of the SEEN objects; UNSEEN objects; shifted backgrounds
  for s in $HELD_OUT; do
    case $s in
      seen) record heldout-seen distractors 4 none 9000 3 ;;
      seen2) record heldout-seen2 distractors 4 none 9050 3 ;;
      unseen) record heldout-unseen unseen 4 none 9100 2 ;;
      background) record heldout-background background 0 backdrop 9200 2
                  record heldout-background background 0 papers 9210 2 ;;
      *) echo "seg_loop: unknown held-out set $s (seen, seen2, unseen, background)" >&2; exit 2 ;;
    esac
  done
}

export_seg() {  # folder every_n: `export seg` of everything in episodes/train, unless done
  [ -f "$OUT/export/$1/data.yaml" ] || "${PY[@]}" export seg --episodes "$OUT/episodes/train" \
    --out "$OUT/export/$1" --format yolo --every-n "$2" --val-fraction 0.12 --seed 0 | tail -1
}

stage_export() { export_seg train 2; }
stage_export_full() { export_seg full 3; }  # the approach-only episodes and the whole demos

train_seg() {  # run data hours lr0 [train seg flags...]: one CPU training run, resumed if interrupted
  local run=$1 data=$2 hours=$3 lr0=$4
  shift 4
  [ -f "$OUT/runs/$run/weights/model_card.json" ] && return  # written when a run ends
  [ -f "$OUT/runs/$run/weights/last.pt" ] && set -- "$@" --resume
  nice -n "$TRAIN_NICE" timeout 7200 .venv/bin/python -m obeyed_core.cli train seg --data "$OUT/export/$data" \
    --device cpu --imgsz "$IMGSZ" --batch 8 --nbs 8 --lr0 "$lr0" --cache ram --workers 2 --patience 0 \
    --epochs 100 --hours "$hours" --project "$OUT/runs" --name "$run" "$@" \
    2>>"$OUT/logs/train-$run.log" | tail -1 | tee "$OUT/train-$run.json"
}

stage_train() { train_seg cpu train "$HOURS" 0.002; }

stage_finetune() {  # the cpu run's last.pt, trained on for $FT_HOURS h on the full export
  train_seg ft full "$FT_HOURS" 0.001 --model "$OUT/runs/cpu/weights/last.pt"
}

json_of() {  # out log cmd...: the command's last stdout line (its JSON) into out, atomically; skip if done.
  local out=$1 log=$2  # the log keeps all of its output, stdout too (sim demo's per-episode lines and reasons)
  shift 2
  [ -s "$out" ] && return
  "$@" 2>>"$log" | tee -a "$log" | tail -n 1 >"$out.tmp"
  [ -s "$out.tmp" ] && mv "$out.tmp" "$out"
}

eval_one() {  # held-out set, segmenter, tag: `obeyed eval segmentation` (pycocotools mask AP) on its episodes
  json_of "$OUT/eval-$1-$3.json" "$OUT/logs/eval-$1-$3.log" "${PY[@]}" eval segmentation \
    --episodes-dir "$OUT/episodes/heldout-$1" --segmenter "$2" --every-n "$EVAL_EVERY" --coco-out "$OUT/coco/$1-$3"
}

stage_eval_ref() { for s in $HELD_OUT; do eval_one "$s" sim sim & eval_one "$s" tabletop tabletop; wait; done; }
stage_eval_yolo() { for s in $HELD_OUT; do eval_one "$s" "$YOLO" "$TAG"; done; }
stage_eval() { stage_eval_ref; stage_eval_yolo; }

ground_one() {  # segmenter tag: eval grounding and a grounded-geometric demo at k = 4, side by side
  local seg=$1 tag=$2
  json_of "$OUT/ground-$tag.json" "$OUT/logs/ground-$tag.log" "${PY[@]}" eval grounding --scenario distractors \
    --k 4 --episodes "$EPISODES_K4" --seed 7000 --size 320x240 --segmenter "$seg" --crossview geometric \
    --max-steps 60 &
  json_of "$OUT/demo-$tag.json" "$OUT/logs/demo-$tag.log" "${PY[@]}" sim demo --scenario distractors --k 4 \
    --episodes "$EPISODES_K4" --seed 7000 --size 320x240 --max-steps 120 --policy grounded-geometric \
    --segmenter "$seg" --crossview geometric &
  wait
}

stage_ground_sim() { ground_one sim sim; }
stage_ground_tabletop() { ground_one tabletop tabletop; }
stage_ground_ref() { stage_ground_sim; stage_ground_tabletop; }
stage_ground_yolo() { ground_one "$YOLO" "$TAG"; }
stage_ground() { stage_ground_ref; stage_ground_yolo; }

stage_plot() {
  .venv/bin/python scripts/seg_loop_eval.py --plot "$OUT/runs/cpu/results.csv" docs/seg_loop_curve.png
}

stage_table() { .venv/bin/python scripts/seg_loop_eval.py --table "$OUT"; }

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(record export train record_heldout eval ground plot table)
for s in "${stages[@]}"; do
  echo "== $s ($(date -u +%H:%M:%S))" >&2
  "stage_$s"
done
