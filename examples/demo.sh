#!/usr/bin/env bash
# `make demo`: the whole FELT pipeline on the embedded example dataset, in about 7 minutes on 2 CPU cores (venv included).
#   raw demos → felt sync → felt train (tiny preset) → felt augment a vision-only copy of held-out
#   episodes (tactile and latent) → baselines → felt metrics against the real tactile data → one table.
# Usage: bash examples/demo.sh [DEMO_DIR] [VENV]
set -euo pipefail
DEMO=${1:-demo}
VENV=${2:-.venv}
PY="$VENV/bin/python"
FELT="$VENV/bin/felt"
mkdir -p "$DEMO"

START=$SECONDS
STEP_START=$SECONDS
STEP_NAME=""
finish_step() {
  if [[ -n "$STEP_NAME" ]]; then
    printf '\033[2m   (%s: %d s; %d s in all)\033[0m\n' "$STEP_NAME" $((SECONDS - STEP_START)) $((SECONDS - START))
  fi
}
step() {
  finish_step
  STEP_NAME="$1"
  STEP_START=$SECONDS
  printf '\n\033[1m== %s\033[0m\n' "$*"
}

# 240 short episodes (one grasp each) at 6 fps: what a small model learns from is the number of
# distinct grasps, not near-duplicate frames (docs/train.md). Held-out episodes come from another seed.
RAW_OPTS=(--duration 2.5 --fps 6)
step "1/7 example raw data: 240 training episodes, 24 held-out episodes (another seed)"
"$PY" examples/make_demo_raw.py "$DEMO/raw" --episodes 240 "${RAW_OPTS[@]}" --overwrite
"$PY" examples/make_demo_raw.py "$DEMO/raw_heldout" --episodes 24 --seed 1 "${RAW_OPTS[@]}" --overwrite

step "2/7 felt sync"
# The per-episode table has 240 rows: the demo shows its closing lines (all of it is in sync_report.json).
"$FELT" sync "$DEMO/raw" "$DEMO/train.zarr" --overwrite --json "$DEMO/sync_report.json" | tail -n 3
"$FELT" sync "$DEMO/raw_heldout" "$DEMO/heldout.zarr" --overwrite | tail -n 3

step "3/7 felt train (tiny preset, CPU, about 4 minutes)"
"$FELT" train "$DEMO/train.zarr" --out "$DEMO/runs/tiny" --preset tiny --overwrite --json "$DEMO/train.json"

step "4/7 felt augment: a vision-only copy of the held-out episodes gets generated tactile data"
"$PY" examples/vision_only_copy.py "$DEMO/heldout.zarr" "$DEMO/heldout_vision_only.zarr" --overwrite
"$FELT" augment "$DEMO/heldout_vision_only.zarr" --runs-dir "$DEMO/runs" --mode tactile
"$FELT" augment "$DEMO/heldout_vision_only.zarr" --runs-dir "$DEMO/runs" --mode latent

step "5/7 baselines on the held-out episodes (predictions written next to the real tactile data)"
"$FELT" baseline nn "$DEMO/train.zarr" "$DEMO/heldout.zarr" --checkpoint "$DEMO/runs/tiny/best.pt" --overwrite
"$FELT" baseline zeros "$DEMO/heldout.zarr" --overwrite

step "6/7 felt metrics: generated vs real tactile on held-out episodes"
"$FELT" metrics "$DEMO/heldout_vision_only.zarr" "$DEMO/heldout.zarr" \
  --json "$DEMO/metrics_felt.json" --report "$DEMO/report" --overwrite
"$FELT" metrics "$DEMO/heldout.zarr" "$DEMO/heldout.zarr" --pred-key camera0_tactile_pred_nn \
  --json "$DEMO/metrics_nn.json" --overwrite
"$FELT" metrics "$DEMO/heldout.zarr" "$DEMO/heldout.zarr" --pred-key camera0_tactile_pred_zeros \
  --json "$DEMO/metrics_zeros.json" --overwrite

step "7/7 summary"
"$PY" examples/demo_summary.py "zeros=$DEMO/metrics_zeros.json" "nearest neighbour=$DEMO/metrics_nn.json" \
  "FELT tiny=$DEMO/metrics_felt.json" --report "$DEMO/report/index.html"
finish_step
printf '\nDone in %d s. Stores: %s/train.zarr, %s/heldout_vision_only.zarr (data/camera0_tactile, data/camera0_tactile_latent);\n' \
  $((SECONDS - START)) "$DEMO" "$DEMO"
printf 'checkpoint: %s/runs/tiny/best.pt; visual report: %s/report/index.html\n' "$DEMO" "$DEMO"
