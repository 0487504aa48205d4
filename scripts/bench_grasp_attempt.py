#!/usr/bin/env python
"""Benchmark of a grasp attempt's time with and without freezing the objects the hand cannot reach
(``AttemptConfig.freeze_margin``), paired on the same attempts, in one run. Prints JSON.

    .venv/bin/python scripts/bench_grasp_attempt.py [--recipe packed pile] [--rounds 12] [--seed 0]
        [--margin 0.05] [--estimator oracle] [--json OUT.json]

For each round two envs are reset with the same seed, one simulating every object throughout
(``freeze_margin: null``) and one with ``--margin``. Both take the same grasps, those the estimator's
``BestGraspPolicy`` picks on the first env's observations, alternating which env steps first, so
that the two are timed side by side on the same core. The pair is followed while it stays the
same scene: until an attempt's outcomes differ, or the objects left on the table differ, or an
object's position after the settling differs by more than ``--tolerance`` (m). Each paired
attempt gives:

- ``outcome_agreement``: attempts with the same outcome / paired attempts, and the attempts that
  differed (``disagreements``);
- ``position_deviation_m``: the largest distance between an object's two positions after the
  settling (median, p95, max over attempts with the same outcome);
- the env step (``env.step``: attempt, settling, new observation) and its motions, median and p95
  in seconds for each env, and their ratio (``speedup``: unfrozen / frozen, median and p95);
- ``frozen``: how many objects each attempt froze, against how many were on the table.

One core (the process is pinned, torch to one thread). The env is made with ``ground_truth=True``
for the oracle's estimates: this is evaluation code.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from simgen.envs import GRASP_ENV_IDS, GraspEnvConfig  # noqa: E402  (importing simgen.envs registers the ids)
from selfsrpe.envs import BestGraspPolicy, EstimatorWrapper  # noqa: E402

ENV_IDS = {recipe: env_id for env_id, recipe in GRASP_ENV_IDS.items()}


def positions(env) -> dict[int, np.ndarray]:
    """World positions (m) of the objects on the table, by instance id."""
    world = env.unwrapped._world
    return {iid: np.asarray(world.client.getBasePositionAndOrientation(body)[0]) for iid, body in world.bodies.items()}


def quantiles(values) -> dict:
    v = np.asarray(values, float)
    if v.size == 0:
        return {"median": None, "p95": None, "max": None, "n": 0}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max()), "n": int(v.size)}


def run_pair(recipe: str, seed: int, margin: float, estimator: str, tolerance: float, first_frozen: bool) -> list[dict]:
    """One round of the two envs in step; returns the paired attempts."""
    attempt = GraspEnvConfig().attempt
    configs = {"full": GraspEnvConfig(attempt=dataclasses.replace(attempt, freeze_margin=None)),
               "frozen": GraspEnvConfig(attempt=dataclasses.replace(attempt, freeze_margin=margin))}
    envs = {k: EstimatorWrapper(gymnasium.make(ENV_IDS[recipe], ground_truth=True, config=c), estimator)
            for k, c in configs.items()}
    policy = BestGraspPolicy.from_env(envs["full"])
    obs = {k: e.reset(seed=seed)[0] for k, e in envs.items()}
    attempts, failed_poses, failed_on = [], [], {}
    order = ("frozen", "full") if first_frozen else ("full", "frozen")
    try:
        while True:
            choice = policy(obs["full"], avoid=failed_poses, avoid_on_instance=failed_on)
            if choice.fallback is not None:
                break
            on_table = len(envs["full"].unwrapped._world.objects)
            out = {}
            for key in order:
                o, _, terminated, truncated, info = envs[key].step(choice.action)
                base = envs[key].unwrapped
                out[key] = {"obs": o, "done": terminated or truncated, "outcome": info["outcome"],
                            "step_s": base.timings["step"][-1], "motion_s": base.timings["attempt_motion"][-1],
                            "frozen": info["frozen_objects"]}
            first, second = positions(envs["full"]), positions(envs["frozen"])
            same_objects = first.keys() == second.keys()
            deviation = (max((float(np.linalg.norm(first[i] - second[i])) for i in first), default=0.0)
                         if same_objects else float("inf"))
            agree = out["full"]["outcome"] == out["frozen"]["outcome"]
            attempts.append({"recipe": recipe, "seed": seed, "on_table": on_table, "agree": agree,
                             "outcomes": [out["full"]["outcome"], out["frozen"]["outcome"]],
                             "deviation_m": deviation, "frozen": out["frozen"]["frozen"],
                             **{f"{k}_{part}": out[k][part] for k in out for part in ("step_s", "motion_s")}})
            if not agree or deviation > tolerance or out["full"]["done"] or out["frozen"]["done"]:
                break
            if out["full"]["outcome"] != "success":
                failed_poses.append(choice.grasp_to_world)
            obs = {k: out[k]["obs"] for k in out}
    finally:
        for e in envs.values():
            e.close()
    return attempts


def summary(attempts: list[dict]) -> dict:
    agreed = [a for a in attempts if a["agree"]]
    speed = [a["full_step_s"] / a["frozen_step_s"] for a in attempts]
    return {
        "paired_attempts": len(attempts),
        "outcome_agreement": len(agreed) / len(attempts) if attempts else None,
        "disagreements": [{"seed": a["seed"], "full": a["outcomes"][0], "frozen": a["outcomes"][1]}
                          for a in attempts if not a["agree"]],
        "position_deviation_m": quantiles([a["deviation_m"] for a in agreed if np.isfinite(a["deviation_m"])]),
        "diverged_objects": sum(1 for a in agreed if not np.isfinite(a["deviation_m"])),
        "successes": {"full": sum(a["outcomes"][0] == "success" for a in attempts),
                      "frozen": sum(a["outcomes"][1] == "success" for a in attempts)},
        "env_step_s": {"full": quantiles([a["full_step_s"] for a in attempts]),
                       "frozen": quantiles([a["frozen_step_s"] for a in attempts])},
        "attempt_motion_s": {"full": quantiles([a["full_motion_s"] for a in attempts]),
                             "frozen": quantiles([a["frozen_motion_s"] for a in attempts])},
        "speedup": quantiles(speed),
        "frozen_objects": quantiles([a["frozen"] for a in attempts]),
        "objects_on_table": quantiles([a["on_table"] for a in attempts]),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipe", nargs="+", default=["packed", "pile"], choices=sorted(ENV_IDS))
    parser.add_argument("--rounds", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0, help="rounds reset with seed + round index")
    parser.add_argument("--margin", type=float, default=0.05, help="freeze_margin (m)")
    parser.add_argument("--estimator", default="oracle")
    parser.add_argument("--tolerance", type=float, default=0.01,
                        help="largest position difference (m) after which a pair is no longer followed")
    parser.add_argument("--json", type=Path, help="also write the JSON here")
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import torch

    torch.set_num_threads(1)
    report = {"machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                          "cores_used": 1},
              "settings": {"rounds": args.rounds, "seed": args.seed, "margin_m": args.margin,
                           "estimator": args.estimator, "tolerance_m": args.tolerance},
              "recipes": {}}
    every = []
    for recipe in args.recipe:
        attempts = []
        for r in tqdm(range(args.rounds), desc=f"{recipe}: paired rounds", unit="round"):
            attempts += run_pair(recipe, args.seed + r, args.margin, args.estimator, args.tolerance,
                                 first_frozen=bool(r % 2))
        report["recipes"][recipe] = summary(attempts)
        every += attempts
    report["all"] = summary(every)
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
