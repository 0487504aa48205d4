#!/usr/bin/env bash
# The main job on the embedded default: set up the machine, generate a small tabletop dataset
# with previews, verify it (checksums, completeness), summarise it, evaluate the centroid and ICP
# baselines and the shipped self-supervised Self-SRPE model (checkpoints/) on it, and run a short
# training on it that shows the losses falling (data/demo/runs/short: log.jsonl, loss_curves.png).
# Re-running completes or reuses data/demo.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export PYOPENGL_PLATFORM=egl
OUT=${OUT:-data/demo}
.venv/bin/simgen generate --scene scenes/tabletop.yaml --num-scenes "${NUM_SCENES:-24}" --out "$OUT" \
  --seed "${SEED:-0}" --workers "${WORKERS:-2}" --previews 4 --resume --depth-model kinect
.venv/bin/simgen verify "$OUT"
.venv/bin/simgen info "$OUT"
for estimator in centroid icp checkpoints/selfsrpe_tabletop.pt; do
  name=$(basename "$estimator" .pt)
  .venv/bin/selfsrpe evaluate --data "$OUT" --estimator "$estimator" --out "$OUT/reports/$name"
done
RUN="$OUT/runs/short"
if [ ! -f "$RUN/model.pt" ]; then
  resume=(); if [ -f "$RUN/config.yaml" ]; then resume=(--resume); fi
  .venv/bin/selfsrpe train --data "$OUT" --out "$RUN" --config configs/train_demo.yaml "${resume[@]}"
fi
.venv/bin/python - "$RUN/log.jsonl" <<'PY'
import json, sys
records = [json.loads(line) for line in open(sys.argv[1])]
def mean(rs, key): return sum(r[key] for r in rs) / len(rs)
first, last = records[:3], records[-3:]
for key in ("loss", "render_pose", "observed_score", "diffusion"):
    print(f"{key:>15}: first steps {mean(first, key):.3f} -> last steps {mean(last, key):.3f}")
print(f"loss curves: {sys.argv[1].rsplit('/', 1)[0]}/loss_curves.png")
PY
.venv/bin/selfsrpe model --checkpoint checkpoints/selfsrpe_tabletop.pt --data "$OUT" --out "$OUT/model_figures"
