#!/usr/bin/env bash
# The reference run of issue 10 (docs/training.md), CPU only:
#  1. generate the training set (tabletop recipe, realistic kinect depth/mask noise, 240 scenes, seed 101)
#     and the held-out sets (48 tabletop scenes, seed 7331; 24 pile scenes, seed 7332; same noise);
#  2. train the self-supervised model and the supervised reference side by side, one thread each,
#     with configs/train_reference.yaml;
#  3. evaluate every estimator on both held-out sets (scripts/results_table.py).
# Outputs: out/ref1, out/sup1 (run folders), out/results_tabletop, out/results_pile.
# Re-running resumes unfinished generation and training.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYOPENGL_PLATFORM=egl
PY=.venv/bin/python
mkdir -p out
gen() {  # recipe scenes seed out
  .venv/bin/simgen generate --scene "scenes/$1.yaml" --num-scenes "$2" --seed "$3" --out "$4" \
    --depth-model kinect --workers "${WORKERS:-2}" --resume
}
gen tabletop "${TRAIN_SCENES:-240}" 101 data/train_tabletop
gen tabletop 48 7331 data/heldout_tabletop
gen pile 24 7332 data/heldout_pile
train() {  # out [--supervised]
  local out=$1; shift
  if [ -f "$out/model.pt" ]; then return 0; fi
  local resume=(); if [ -f "$out/config.yaml" ]; then resume=(--resume); fi
  .venv/bin/selfsrpe train "$@" --data data/train_tabletop --out "$out" --config configs/train_reference.yaml "${resume[@]}"
}
train out/ref1 > out/ref1.train.log 2>&1 &
self_pid=$!
train out/sup1 --supervised > out/sup1.train.log 2>&1 &
sup_pid=$!
wait "$self_pid" && wait "$sup_pid"
$PY scripts/results_table.py --data data/heldout_tabletop --run out/ref1 --supervised-run out/sup1 --out out/results_tabletop
$PY scripts/results_table.py --data data/heldout_pile --run out/ref1 --supervised-run out/sup1 --out out/results_pile \
  --no-upright
$PY scripts/check_pose_score.py --data data/heldout_tabletop --json out/results_tabletop/pose_score_check.json
