"""Is a wrong network pose a search failure or a tie of the score? Measured on the grasp env's scenes.

For each reset seed, the env's first observation (``ground_truth=True``, evaluation only) goes
through the network's own selection and refinement (``SelfSRPE.estimate``; the box steps after it
are left out, they do not turn a pose by more than 15°). For each instance it scores, with the
network's selection score (``pose_score.visible_score``, the same settings):

- the estimate;
- the true pose, refined by the network's test-time refinement from there (the prior is not the
  instance's shape, so the score's optimum near the truth is not exactly the truth);
- the estimate and its half turns about its NOCS axes, each refined, the best kept
  (``pose_refinement.half_turn_restart``, what ``RefinementConfig.half_turn_restarts`` does).

An estimate more than ``--wrong-deg`` off the truth whose refined truth scores better is a
search failure (another start would have found a better pose); one whose refined truth scores
the same or worse is a tie or a preference of the score (no search fixes it). Rotation errors
follow the evaluation: about y only for the y-symmetric categories.

    python scripts/pose_ambiguity.py --recipe pile --seeds 500 520 \
        --estimator-config configs/network_no_upright.yaml

Prints JSON: per category the instances, the wrong estimates, how many of those the refined
truth scores better, how many the best flip puts right, how many right ones it breaks, and the
median relative score gap (refined truth minus estimate, over the estimate's) of the wrong ones.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import torch
from tqdm import tqdm

def instance_rows(estimator, env, seed: int) -> list[dict]:
    """One dict per observed instance of the env's first observation after ``reset(seed=seed)``."""
    from simgen import Y_SYMMETRIC_CATEGORIES
    from selfsrpe.data.batching import view_batch
    from selfsrpe.envs.observation_bridge import view_from_observation
    from selfsrpe.evaluation.errors import rotation_error_deg
    from selfsrpe.model.hypotheses import pose_shapes
    from selfsrpe.model.pose_refinement import half_turn_restart, refine_poses
    from selfsrpe.model.pose_score import up_in_camera, visible_score

    obs, info = env.reset(seed=seed)
    truth = info["ground_truth"]
    view = view_from_observation(obs)
    if len(view.instance_ids) == 0:
        return []
    model, config = estimator.model, estimator.model.config
    rng, generator = estimator.view_generators(seed, 0)
    batch, categories = view_batch(view, env.unwrapped.priors, config.observed_points, config.prior_points, rng)
    k = len(categories)
    up = up_in_camera(torch.as_tensor(view.camera_to_world, dtype=batch.points.dtype)).expand(k, 3)
    with torch.no_grad():
        result = model.estimate(batch, estimator.sampler, generator=generator, up=up)
    shape = result.posed_shape if result.posed_shape is not None else result.shape

    def refined(R, t, s):  # (K, H, ...) starts -> the best refined of each instance
        return refine_poses(shape, R, t, s, batch.points, batch.mask, config.score, up, config.refinement)

    R_est, t_est, s_est = result.rotation, result.translation, result.scale
    posed = pose_shapes(shape, R_est[:, None], t_est[:, None], s_est[:, None])
    score_est = visible_score(posed, s_est[:, None], batch.points, batch.mask, config.score, R_est[:, None], up)[:, 0]
    R_true = torch.as_tensor(truth["rotation"], dtype=R_est.dtype)
    R_ref, _, _, score_true = refined(R_true[:, None], torch.as_tensor(truth["translation"], dtype=R_est.dtype)[:, None],
                                      torch.as_tensor(truth["scale"], dtype=R_est.dtype)[:, None])
    R_flip, _, _, score_flip = half_turn_restart(shape, R_est, t_est, s_est, batch.points, batch.mask, config.score,
                                                 up, config.refinement)
    rows = []
    for i, category in enumerate(categories):
        symmetric = category in Y_SYMMETRIC_CATEGORIES
        rows.append({
            "seed": seed, "category": category,
            "error_deg": rotation_error_deg(R_est[i].numpy(), R_true[i].numpy(), symmetric),
            "refined_truth_error_deg": rotation_error_deg(R_ref[i].numpy(), R_true[i].numpy(), symmetric),
            "best_flip_error_deg": rotation_error_deg(R_flip[i].numpy(), R_true[i].numpy(), symmetric),
            "score": float(score_est[i]), "refined_truth_score": float(score_true[i]),
            "best_flip_score": float(score_flip[i]),
        })
    return rows


def summary(rows: list[dict], wrong_deg: float) -> dict:
    out = {}
    for category in sorted({r["category"] for r in rows}) + ["all"]:
        rs = [r for r in rows if category in ("all", r["category"])]
        wrong = [r for r in rs if r["error_deg"] > wrong_deg]
        out[category] = {
            "instances": len(rs),
            "wrong": len(wrong),
            "wrong_beyond_135_deg": sum(r["error_deg"] > 135 for r in rs),
            "wrong_where_refined_truth_scores_better": sum(r["refined_truth_score"] < r["score"] for r in wrong),
            "wrong_put_right_by_best_flip": sum(r["best_flip_error_deg"] <= wrong_deg for r in wrong),
            "right_made_wrong_by_best_flip": sum(r["error_deg"] <= wrong_deg < r["best_flip_error_deg"] for r in rs),
            "wrong_median_relative_score_gap": (round(statistics.median(
                (r["refined_truth_score"] - r["score"]) / r["score"] for r in wrong), 4) if wrong else None),
        }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default="pile", choices=("tabletop", "packed", "pile"))
    p.add_argument("--seeds", type=int, nargs=2, default=(500, 520), metavar=("FIRST", "END"),
                   help="reset seeds FIRST..END-1 (the benchmark's rounds use other seeds)")
    p.add_argument("--checkpoint", default="checkpoints/selfsrpe_tabletop.pt")
    p.add_argument("--estimator-config", type=Path, default=None,
                   help="NetworkEstimatorConfig YAML, e.g. configs/network_no_upright.yaml on pile")
    p.add_argument("--wrong-deg", type=float, default=45.0, help="an estimate this far off is wrong")
    p.add_argument("--rows", type=Path, default=None, help="also write every instance's row to this JSON file")
    args = p.parse_args(argv)
    if args.seeds[1] <= args.seeds[0]:
        p.error(f"--seeds {args.seeds[0]} {args.seeds[1]}: END must exceed FIRST")
    import gymnasium

    import simgen.envs  # noqa: F401  (registers the ids)
    from selfsrpe.estimators.registry import make_estimator

    torch.set_num_threads(1)
    estimator = make_estimator(args.checkpoint, config=args.estimator_config)
    env = gymnasium.make(f"simgen/{args.recipe.capitalize()}Grasp-v0", ground_truth=True)
    rows = []
    try:
        for seed in tqdm(range(*args.seeds), desc=f"{args.recipe} resets", unit="scene"):
            rows.extend(instance_rows(estimator, env, seed))
    finally:
        env.close()
    if args.rows is not None:
        args.rows.write_text(json.dumps(rows, indent=1))
    print(json.dumps({"recipe": args.recipe, "seeds": list(args.seeds), "checkpoint": args.checkpoint,
                      "estimator_config": None if args.estimator_config is None else str(args.estimator_config),
                      "wrong_deg": args.wrong_deg, "per_category": summary(rows, args.wrong_deg)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
