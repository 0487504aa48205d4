#!/usr/bin/env bash
# The main job on the embedded default: set up the machine, generate a small tabletop
# dataset with previews, verify it (checksums, completeness), summarise it, evaluate the
# centroid and ICP baselines on it, and describe the (untrained) Self-SRPE network with
# pictures of its pyramid on the first scene.
# Re-running completes or reuses data/demo.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export PYOPENGL_PLATFORM=egl
OUT=${OUT:-data/demo}
.venv/bin/simgen generate --scene scenes/tabletop.yaml --num-scenes "${NUM_SCENES:-24}" --out "$OUT" \
  --seed "${SEED:-0}" --workers "${WORKERS:-2}" --previews 4 --resume
.venv/bin/simgen verify "$OUT"
.venv/bin/simgen info "$OUT"
for estimator in centroid icp; do
  .venv/bin/selfsrpe evaluate --data "$OUT" --estimator "$estimator" --out "$OUT/reports/$estimator"
done
.venv/bin/selfsrpe model --data "$OUT" --out "$OUT/model_figures"
