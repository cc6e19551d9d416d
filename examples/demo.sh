#!/usr/bin/env bash
# `make demo`: the whole FELT pipeline on the embedded example dataset.
#   raw demos → felt sync → felt train (tiny preset) → felt augment a vision-only copy of held-out
#   episodes (tactile and latent) → baselines → felt metrics against the real tactile data.
# Usage: bash examples/demo.sh [DEMO_DIR] [VENV]
set -euo pipefail
DEMO=${1:-demo}
VENV=${2:-.venv}
PY="$VENV/bin/python"
FELT="$VENV/bin/felt"
mkdir -p "$DEMO"

step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }

# 60 short episodes (one grasp each) at 15 fps: what a small model learns from is the number of
# distinct grasps, not near-duplicate frames (60 x 2.5 s scores clearly better than 30 x 5 s, the
# same frame count; make_demo_raw.py's default is 60 fps, which works the same, 4x slower).
RAW_OPTS=(--duration 2.5 --fps 15)
step "1/6 example raw data: 60 training episodes, 8 held-out episodes (another seed)"
"$PY" examples/make_demo_raw.py "$DEMO/raw" --episodes 60 "${RAW_OPTS[@]}" --overwrite
"$PY" examples/make_demo_raw.py "$DEMO/raw_heldout" --episodes 8 --seed 1 "${RAW_OPTS[@]}" --overwrite

step "2/6 felt sync"
"$FELT" sync "$DEMO/raw" "$DEMO/train.zarr" --overwrite --json "$DEMO/sync_report.json"
"$FELT" sync "$DEMO/raw_heldout" "$DEMO/heldout.zarr" --overwrite

step "3/6 felt train (tiny preset, CPU)"
"$FELT" train "$DEMO/train.zarr" --out "$DEMO/runs/tiny" --preset tiny --overwrite --json "$DEMO/train.json"

step "4/6 felt augment: a vision-only copy of the held-out episodes gets generated tactile data"
"$PY" examples/vision_only_copy.py "$DEMO/heldout.zarr" "$DEMO/heldout_vision_only.zarr" --overwrite
"$FELT" augment "$DEMO/heldout_vision_only.zarr" --runs-dir "$DEMO/runs" --mode tactile
"$FELT" augment "$DEMO/heldout_vision_only.zarr" --runs-dir "$DEMO/runs" --mode latent

step "5/6 baselines on the held-out episodes (predictions written next to the real tactile data)"
"$FELT" baseline nn "$DEMO/train.zarr" "$DEMO/heldout.zarr" --checkpoint "$DEMO/runs/tiny/best.pt" --overwrite
"$FELT" baseline zeros "$DEMO/heldout.zarr" --overwrite

step "6/6 felt metrics: generated vs real tactile on held-out episodes"
"$FELT" metrics "$DEMO/heldout_vision_only.zarr" "$DEMO/heldout.zarr" \
  --json "$DEMO/metrics_felt.json" --report "$DEMO/report" --overwrite
"$FELT" metrics "$DEMO/heldout.zarr" "$DEMO/heldout.zarr" --pred-key camera0_tactile_pred_nn \
  --json "$DEMO/metrics_nn.json" --overwrite --no-lpips
"$FELT" metrics "$DEMO/heldout.zarr" "$DEMO/heldout.zarr" --pred-key camera0_tactile_pred_zeros \
  --json "$DEMO/metrics_zeros.json" --overwrite --no-lpips

printf '\nDone. Stores: %s/train.zarr, %s/heldout_vision_only.zarr (data/camera0_tactile, data/camera0_tactile_latent);\n' "$DEMO" "$DEMO"
printf 'checkpoint: %s/runs/tiny/best.pt; report: %s/report/index.html\n' "$DEMO" "$DEMO"
