#!/usr/bin/env bash
# A self-supervised model for the pile recipe, CPU only. Tried on 2026-12-18 and not shipped: it came
# out no better than the tabletop model on piles (docs/grasping.md, "Laptop lids, and a network
# trained on piles"); kept so that the run can be repeated and varied.
#  1. generate the unlabeled pile training set (240 kinect scenes, seed 8101) and the held-out pile
#     set (24 kinect scenes, seed 7332; the one the README's pile rows use);
#  2. train with configs/train_pile.yaml (one thread; 1400 steps, about 70 min on a 2-core machine);
#  3. ship-like settings (fast_steps 2, as checkpoints/selfsrpe_tabletop.pt), then evaluate it and the
#     shipped tabletop model (without its upright term) on the held-out pile set.
# Outputs: out/pile1 (run folder), out/eval_heldout_pile_{pile1,shipped}. Re-running resumes.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYOPENGL_PLATFORM=egl
gen() {  # recipe scenes seed out
  .venv/bin/simgen generate --scene "scenes/$1.yaml" --num-scenes "$2" --seed "$3" --out "$4" \
    --depth-model kinect --workers "${WORKERS:-2}" --resume
}
gen pile "${TRAIN_SCENES:-240}" 8101 data/train_pile
gen pile 24 7332 data/heldout_pile
if [ ! -f out/pile1/model.pt ]; then
  resume=(); if [ -f out/pile1/config.yaml ]; then resume=(--resume); fi
  .venv/bin/selfsrpe train --data data/train_pile --out out/pile1 --config configs/train_pile.yaml "${resume[@]}"
fi
printf 'fast_steps: 2\n' > out/pile1/inference.yaml
.venv/bin/selfsrpe evaluate --data data/heldout_pile --estimator out/pile1 --estimator-config out/pile1/inference.yaml \
  --out out/eval_heldout_pile_pile1
.venv/bin/selfsrpe evaluate --data data/heldout_pile --estimator checkpoints/selfsrpe_tabletop.pt \
  --estimator-config configs/network_no_upright.yaml --out out/eval_heldout_pile_shipped
