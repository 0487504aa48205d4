"""Does a pose score prefer the true pose over its upside-down flip and over the best wrong hypothesis?

Evaluation code (it reads ground truth; training never runs it). For every observed instance of a
dataset, the category prior is posed by the instance's true similarity (R, t, s) and scored against
the observed partial cloud, as training scores it; then

- the flip: R Rx(180°) (upside down, same centre and scale);
- the best wrong hypothesis: the lowest score among the 60 rotations R g (g in the icosahedral
  group) that are more than 30° from the truth (for y-symmetric categories: the y axes differ by
  more than 30°).

Prints JSON and a Markdown table: per category, the fraction of instances where the truth scores
strictly better than the flip and than the best wrong hypothesis, for the paper's plain Chamfer
(Eq. 13) and for the training score (``selfsrpe.model.pose_score``, with and without the upright term).

    python scripts/check_pose_score.py --data data/heldout_tabletop [--max-scenes 48] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from simgen import Y_SYMMETRIC_CATEGORIES  # noqa: E402
from simgen.dataset.ground_truth_reader import GroundTruthReader  # noqa: E402
from simgen.dataset.observation_reader import ObservationReader  # noqa: E402
from selfsrpe.data.batching import resample_points  # noqa: E402
from selfsrpe.geometry.rotation_group import icosahedral_rotations  # noqa: E402
from selfsrpe.model.hypotheses import chamfer_squared, pose_shapes  # noqa: E402
from selfsrpe.model.pose_score import ScoreConfig, up_in_camera, visible_score  # noqa: E402
from selfsrpe.randomness import item_rng  # noqa: E402

FLIP = np.diag([1.0, -1.0, -1.0])  # Rx(180°): NOCS y -> -y


def candidate_rotations(R: np.ndarray, symmetric: bool) -> tuple[np.ndarray, np.ndarray]:
    """(62, 3, 3): truth, flip, then R g for the 60 group elements; and (60,) bool 'wrong' mask."""
    group = R[None] @ icosahedral_rotations()
    if symmetric:
        angle = np.degrees(np.arccos(np.clip(group[:, :, 1] @ R[:, 1], -1, 1)))
    else:
        angle = np.degrees(np.arccos(np.clip((np.einsum("gij,ij->g", group, R) - 1) / 2, -1, 1)))
    return np.concatenate([R[None], (R @ FLIP)[None], group]), angle > 30.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--max-scenes", type=int, default=48)
    parser.add_argument("--points", type=int, default=256, help="observed points per instance (as the network)")
    parser.add_argument("--shape-points", type=int, default=256, help="prior points posed (as the network)")
    parser.add_argument("--upright-weight", type=float, default=0.5)
    parser.add_argument("--json", help="also write the JSON here")
    args = parser.parse_args(argv)

    obs_reader, gt_reader = ObservationReader(args.data), GroundTruthReader(args.data)
    priors = obs_reader.priors()
    scores = {"chamfer (Eq. 13)": None, "visible": ScoreConfig(kind="visible"),
              f"visible + upright {args.upright_weight:g}": ScoreConfig(kind="visible",
                                                                       upright_weight=args.upright_weight)}
    wins = {name: defaultdict(lambda: np.zeros(2)) for name in scores}
    counts = defaultdict(int)
    for scene in obs_reader.indices[:args.max_scenes]:
        for v, view in enumerate(obs_reader.scene(scene).views):
            truths = {g.instance_id: g for g in gt_reader.view(scene, v)}
            up = up_in_camera(torch.as_tensor(view.camera_to_world, dtype=torch.float32))
            for i, iid in enumerate(view.instance_ids):
                gt, category = truths[int(iid)], str(view.categories[i])
                rng = item_rng(0, scene, v, int(iid))
                pts = view.points[i]
                pts = pts[rng.choice(len(pts), min(args.points, len(pts)), replace=False)]
                shape = torch.as_tensor(resample_points(priors[category], args.shape_points, rng), dtype=torch.float32)
                rots, wrong = candidate_rotations(gt.rotation.astype(np.float64), gt.symmetric_about_y)
                R = torch.as_tensor(rots, dtype=torch.float32)[None]
                h = R.shape[1]
                t = torch.as_tensor(gt.translation, dtype=torch.float32).expand(1, h, 3)
                s = torch.full((1, h), float(gt.scale))
                posed = pose_shapes(shape[None], R, t, s)
                observed = torch.as_tensor(pts, dtype=torch.float32)[None]
                mask = torch.ones(observed.shape[:2], dtype=torch.bool)
                counts[category] += 1
                for name, cfg in scores.items():
                    if cfg is None:
                        value = chamfer_squared(posed, observed, mask)[0]
                    else:
                        value = visible_score(posed, s, observed, mask, cfg, R, up[None])[0]
                    value = value.numpy()
                    wins[name][category] += [value[0] < value[1], value[0] < value[2:][wrong].min()]
    categories = sorted(counts)
    table = {name: {c: {"truth_beats_flip": float(w[c][0] / counts[c]),
                        "truth_beats_best_wrong": float(w[c][1] / counts[c])} for c in categories}
             for name, w in wins.items()}
    for name, w in wins.items():
        total = sum(counts.values())
        table[name]["mean over instances"] = {"truth_beats_flip": float(sum(w[c][0] for c in categories) / total),
                                              "truth_beats_best_wrong": float(sum(w[c][1] for c in categories) / total)}
    out = {"data": args.data, "scenes": min(args.max_scenes, len(obs_reader)), "instances": dict(counts),
           "scores": table}
    print(json.dumps(out, indent=1))
    print("\n| score | " + " | ".join(categories) + " | all |\n|---|" + "---|" * (len(categories) + 1))
    for name in table:
        cells = [f"{100 * table[name][c]['truth_beats_flip']:.0f} / {100 * table[name][c]['truth_beats_best_wrong']:.0f}"
                 for c in categories + ["mean over instances"]]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\ncells: % of instances where the true pose scores better than its flip / than the best wrong hypothesis")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
