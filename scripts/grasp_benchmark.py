"""Clutter-removal benchmark (VGN's protocol) of pose estimators driving grasps in simgen's envs.

    python scripts/grasp_benchmark.py --estimator oracle icp floor checkpoints/selfsrpe_tabletop.pt \
        --recipe packed pile --rounds 10 --seed 0 --out out/grasp_bench

For each recipe and each estimator: ``--rounds`` episodes (rounds) of ``simgen/<Recipe>Grasp-v0``,
round r reset with the same seed for every estimator (so each estimator clears the same scenes).
In a round the policy grasps until the table is clear, two attempts in a row fail, the policy finds
no feasible grasp (VGN: "no grasp detected"), or the step limit (``GraspEnvConfig.max_attempts``). Estimators: ``oracle`` (the true pose and shape: the upper
bound), ``oracle_prior`` (the true pose and scale with the category prior as the shape, as the
shipped network plans on: the oracle's gap to it is the shape's share of a network's gap),
``oracle_prior_box`` (that prior stretched to the true box), ``centroid``, ``icp``, a Self-SRPE
checkpoint (``.pt``) — all through
``selfsrpe.envs.EstimatorWrapper`` and ``BestGraspPolicy`` (grasp sets from the estimated pose, size
and shape, filtered against the observed cloud; a failed grasp is not tried again) — and ``floor``,
the pose-free floor: a top-down grasp at the centroid of the most visible instance's cloud,
closing across its narrow horizontal direction (an instance it failed on is not tried again).

Writes ``OUT/results.json`` (per recipe and estimator: ``grasp_success_rate`` = successful
attempts / attempts, ``declutter_rate`` = objects grasped / objects placed, the counts, the
rates' Wilson 95 % intervals (``grasp_success_ci95``, ``declutter_ci95``;
``selfsrpe.evaluation.rates``), per category, outcome and fallback counts, timings, and every
attempt with the pose error of the grasped instance's estimate), ``OUT/results.md`` (tables) and
``OUT/episode_<recipe>_<estimator>.gif`` (round 0 of each, the attempt's frames).

Each round is kept as it finishes in ``OUT/rounds/<recipe>/<estimator>/round_NNN.json`` with the
settings it ran with; ``--resume`` reuses the kept rounds of a run that stopped (or extends a run
to more ``--rounds``: round r's seed does not depend on how many there are), and refuses one kept
with other settings.

Timings are measured on ``--cores`` cores (default 1: the process is pinned to one CPU and torch
to one thread); ``env_attempt_*`` is the whole env step (the attempt, the settling after it and
the new observation), and ``env_attempt_motion_*``, ``env_settle_*`` and ``env_observe_*`` are
its parts. The env is made with ``ground_truth=True``:
this is evaluation code; only the oracle's estimates and the pose errors read it.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import gymnasium
import numpy as np
from tqdm import tqdm

import simgen.envs  # registers the ids (GRASP_ENV_IDS below)
from selfsrpe.envs import BestGraspPolicy, EstimatorWrapper, centroid_topdown_action
from selfsrpe.envs.estimator_wrapper import ORACLE_NAMES
from selfsrpe.evaluation.errors import relative_scale_error, rotation_error_deg, translation_error_cm
from selfsrpe.evaluation.rates import wilson_interval

RECIPE_IDS = {recipe: env_id for env_id, recipe in simgen.envs.GRASP_ENV_IDS.items()}
FLOOR = "floor"


def round_seed(seed: int, recipe: str, round_index: int) -> int:
    """The reset seed of round ``round_index`` of ``recipe`` (the same for every estimator)."""
    key = int.from_bytes(recipe.encode(), "little")
    return int(np.random.SeedSequence([seed, key, round_index]).generate_state(1, np.uint32)[0])


def estimator_label(name: str) -> str:
    return Path(name).stem if name.endswith(".pt") else name


def pose_errors(info_before: dict, estimates: list, instance_id: int) -> dict:
    """Errors of the estimate of ``instance_id`` against the truth of the observation it came from."""
    truth = info_before.get("ground_truth")
    if truth is None or instance_id == 0:
        return {}
    rows = np.flatnonzero(truth["instance_ids"] == instance_id)
    est = next((e for e in estimates if int(e.instance_id) == instance_id), None)
    if len(rows) == 0 or est is None:
        return {}
    k = int(rows[0])
    # mugs count as asymmetric here (the env's truth does not say whether the handle is visible)
    symmetric = truth["symmetry"][k] == "y"
    return {
        "rotation_error_deg": float(rotation_error_deg(est.rotation, truth["rotation"][k], symmetric)),
        "translation_error_cm": float(translation_error_cm(est.translation, truth["translation"][k])),
        "scale_error": float(relative_scale_error(est.scale, truth["scale"][k])),
    }


def run_round(env_id: str, estimator, name: str, seed: int, record: bool, attempt_fallbacks: bool = False,
              planner=None) -> dict:
    """One episode; returns its attempts, counts, timings and (``record``) the frames.

    When the policy finds no feasible grasp (a ``GraspChoice.fallback``) the round ends, as in
    VGN, unless ``attempt_fallbacks``. ``planner``: the policy's ``PlannerConfig`` (None: the
    defaults).
    """
    env = gymnasium.make(env_id, ground_truth=True, render_mode="rgb_array" if record else None)
    base = env.unwrapped
    wrapped = env if name == FLOOR else EstimatorWrapper(env, estimator)
    policy = None if name == FLOOR else BestGraspPolicy.from_env(env, planner=planner)
    t0 = time.perf_counter()
    obs, info = wrapped.reset(seed=seed)
    reset_total = time.perf_counter() - t0
    estimate_s = [reset_total - base.timings["reset"][-1]]
    placed = collections.Counter(info["placed_categories"].values())
    attempts, frames, failed_poses, failed_instances = [], [], [], set()
    failed_on_instance: dict[int, list[np.ndarray]] = {}  # instance id -> grasp -> object poses that failed
    if record:
        frames.append(base.render())
    while True:
        t0 = time.perf_counter()
        if name == FLOOR:
            slots = [k for k in np.flatnonzero(obs["valid"]) if int(obs["instance_ids"][k]) not in failed_instances]
            slots = slots or list(np.flatnonzero(obs["valid"]))
            slot = int(max(slots, key=lambda k: obs["visible_pixels"][k]))
            action = centroid_topdown_action(obs, slot, base.gripper, codec=base.action_codec)
            instance_id, fallback, estimates, grasp_pose = int(obs["instance_ids"][slot]), None, [], None
        else:
            choice = policy(obs, avoid=failed_poses, avoid_on_instance=failed_on_instance)
            action, instance_id, fallback = choice.action, choice.instance_id, choice.fallback
            estimates, grasp_pose = list(wrapped.last_estimates), choice.grasp_to_world
            if fallback is not None and not attempt_fallbacks:
                info = {**info, "truncation": "no_grasp"}  # VGN: the round ends when no grasp is found
                break
        policy_s = time.perf_counter() - t0
        categories = dict(zip(info["ground_truth"]["instance_ids"].tolist(), info["ground_truth"]["categories"]))
        errors = pose_errors(info, estimates, instance_id)
        t0 = time.perf_counter()
        obs, reward, terminated, truncated, new_info = wrapped.step(action)
        step_total = time.perf_counter() - t0
        env_step = base.timings["step"][-1]
        step_parts = {f"env_{k}_s": base.timings[k][-1] for k in ("attempt_motion", "settle", "observe")}
        estimate_s.append(step_total - env_step)
        success = new_info["outcome"] == "success"
        if not success:
            failed_instances.add(instance_id)
            if grasp_pose is not None:
                failed_poses.append(grasp_pose)
            if name != FLOOR and choice.grasp_to_object is not None:
                failed_on_instance.setdefault(instance_id, []).append(choice.grasp_to_object)
        attempts.append({
            "instance_id": instance_id, "category": categories.get(instance_id, ""), "outcome": new_info["outcome"],
            "fallback": fallback, "knocked_off": new_info["knocked_off"],
            "collided_with": ("target" if new_info["collided_with"] == instance_id else
                              "table" if new_info["collided_with"] == 0 else
                              None if new_info["collided_with"] is None else "other object"), "policy_s": policy_s, "env_step_s": env_step,
            **step_parts, "settle_steps": new_info["settle_steps"],
            **errors,
        })
        if record:
            frames.extend(base.attempt_frames)
            frames.append(base.render())
        info = new_info
        if terminated or truncated:
            break
    removed = collections.Counter(a["category"] for a in attempts if a["outcome"] == "success")
    env.close()
    return {"seed": seed, "recorded": record, "placed": dict(placed), "removed": dict(removed), "attempts": attempts,
            "truncation": info.get("truncation"), "reset_s": base.timings["reset"][-1],
            "estimate_s": estimate_s, "frames": frames}


def summarise(rounds: list[dict]) -> dict:
    attempts = [a for r in rounds for a in r["attempts"]]
    placed = sum((collections.Counter(r["placed"]) for r in rounds), collections.Counter())
    removed = sum((collections.Counter(r["removed"]) for r in rounds), collections.Counter())
    successes = sum(a["outcome"] == "success" for a in attempts)
    per_category = {}
    for c in sorted(placed):
        tried = [a for a in attempts if a["category"] == c]
        ok = sum(a["outcome"] == "success" for a in tried)
        per_category[c] = {"attempts": len(tried), "successes": ok,
                           "grasp_success_rate": ok / len(tried) if tried else None,
                           "placed": placed[c], "removed": removed[c], "declutter_rate": removed[c] / placed[c]}
    errors = {k: [a[k] for a in attempts if k in a] for k in ("rotation_error_deg", "translation_error_cm", "scale_error")}
    # rounds that rendered frames for the GIF are left out of the timings (unless there is no other)
    timed = [r for r in rounds if not r["recorded"]] or rounds
    step_times = [a["env_step_s"] for r in timed for a in r["attempts"]]
    reset_times = [r["reset_s"] for r in timed]
    estimate_times = [t for r in timed for t in r["estimate_s"]]
    policy_times = [a["policy_s"] for r in timed for a in r["attempts"]]
    return {
        "rounds": len(rounds), "attempts": len(attempts), "successes": successes,
        "grasp_success_rate": successes / len(attempts) if attempts else None,
        "grasp_success_ci95": wilson_interval(successes, len(attempts)),
        "objects_placed": sum(placed.values()), "objects_removed": sum(removed.values()),
        "declutter_rate": sum(removed.values()) / sum(placed.values()),
        "declutter_ci95": wilson_interval(sum(removed.values()), sum(placed.values())),
        "knocked_off": sum(len(a["knocked_off"]) for a in attempts),
        "outcomes": dict(collections.Counter(a["outcome"] for a in attempts)),
        "collisions_with": dict(collections.Counter(a["collided_with"] for a in attempts if a["collided_with"])),
        "fallbacks": dict(collections.Counter(str(a["fallback"]) for a in attempts)),
        "truncations": dict(collections.Counter(str(r["truncation"]) for r in rounds)),
        "per_category": per_category,
        "median_pose_errors_of_grasped_instances": {k: float(np.median(v)) if v else None for k, v in errors.items()},
        "timing_s": {
            "env_attempt_median": float(np.median(step_times)) if step_times else None,
            "env_attempt_p95": float(np.percentile(step_times, 95)) if step_times else None,
            **step_part_timings(timed),
            "env_reset_median": float(np.median(reset_times)), "env_reset_p95": float(np.percentile(reset_times, 95)),
            "estimate_per_observation_median": float(np.median(estimate_times)),
            "policy_per_attempt_median": float(np.median(policy_times)) if policy_times else None,
        },
        "episodes": [{k: v for k, v in r.items() if k != "frames"} for r in rounds],
    }


def step_part_timings(rounds: list[dict]) -> dict:
    """Median and p95 seconds of each part of an env step over the attempts of ``rounds``: the
    attempt's motions (pre-grasp to lift and check), the settling after it, the new observation."""
    out = {}
    for part in ("attempt_motion", "settle", "observe"):
        times = [a[f"env_{part}_s"] for r in rounds for a in r["attempts"]]
        out[f"env_{part}_median"] = float(np.median(times)) if times else None
        out[f"env_{part}_p95"] = float(np.percentile(times, 95)) if times else None
    return out


def write_gif(frames: list[np.ndarray], path: Path, size: int = 320) -> None:
    from PIL import Image

    images = []
    for f in frames:
        image = Image.fromarray(f)
        image.thumbnail((size, size))
        images.append(image.convert("P", palette=Image.Palette.ADAPTIVE, colors=128))
    images[0].save(path, save_all=True, append_images=images[1:], duration=400, loop=0)


def round_path(out: Path, recipe: str, label: str, round_index: int) -> Path:
    """Where round ``round_index`` of ``label`` on ``recipe`` is kept (``--resume`` reads it back)."""
    return out / "rounds" / recipe / label / f"round_{round_index:03d}.json"


def round_settings(protocol: dict, recipe: str, name: str, seed: int) -> dict:
    """What a kept round must share with this run to be reused: its reset seed, the estimator and
    its settings file, its planner (``--planner-for``, else ``--planner``), the fallback rule, and
    the env's attempt settings (a round kept before ``AttemptConfig.freeze_margin`` has none)."""
    return {"reset_seed": seed, "estimator": name,
            "estimator_config": protocol["estimator_configs"].get(f"{recipe}/{name}"),
            "planner": protocol.get("estimator_planners", {}).get(f"{recipe}/{name}", protocol["planner"]),
            "attempt_fallbacks": protocol["attempt_fallbacks"], "env_attempt": protocol["env_attempt"]}


def write_round(path: Path, settings: dict, round_result: dict) -> None:
    """Keep one finished round (without its frames), written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"settings": settings, "round": {k: v for k, v in round_result.items() if k != "frames"}},
                              indent=1))
    tmp.replace(path)


def read_round(path: Path, settings: dict) -> dict | None:
    """The round kept at ``path``, or None if there is none; a ValueError naming the file and the
    setting that differs if it was run with other settings (a mixed benchmark would be wrong)."""
    if not path.is_file():
        return None
    kept = json.loads(path.read_text())
    theirs, ours = kept.get("settings", {}), json.loads(json.dumps(settings))  # ours as JSON reads it back
    differ = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
    if differ:
        raise ValueError(f"--resume: {path} was run with other settings ({', '.join(differ)} differ); "
                         "remove it or use another --out")
    return {**kept["round"], "frames": [], "resumed": True}


def percent_with_interval(rate: float | None, interval) -> str:
    """``rate`` as a percentage with its 95 % interval, e.g. ``78.9 % (57–91)``; "–" without one."""
    if rate is None:
        return "–"
    return f"{100 * rate:.1f} %" + ("" if interval is None else f" ({100 * interval[0]:.0f}–{100 * interval[1]:.0f})")


def markdown(results: dict) -> str:
    lines = ["Rates with their Wilson 95 % intervals (attempts, or objects, taken as independent).", "",
             "| recipe | estimator | grasp success | declutter | attempts | rounds | median rot. err. (°) | "
             "median trans. err. (cm) |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for recipe, by_estimator in results["results"].items():
        for name, s in by_estimator.items():
            e = s["median_pose_errors_of_grasped_instances"]
            fmt = lambda v: "–" if v is None else f"{v:.1f}"  # noqa: E731
            rate = percent_with_interval(s["grasp_success_rate"], s.get("grasp_success_ci95"))
            declutter = percent_with_interval(s["declutter_rate"], s.get("declutter_ci95"))
            lines.append(f"| {recipe} | {name} | {rate} | {declutter} "
                         f"| {s['attempts']} | {s['rounds']} | {fmt(e['rotation_error_deg'])} | "
                         f"{fmt(e['translation_error_cm'])} |")
    lines += ["", "Per category (grasp success / declutter):", "",
              "| recipe | estimator | " + " | ".join(sorted({c for r in results["results"].values() for s in r.values()
                                                           for c in s["per_category"]})) + " |"]
    cats = sorted({c for r in results["results"].values() for s in r.values() for c in s["per_category"]})
    lines.append("|---|---|" + "---:|" * len(cats))
    for recipe, by_estimator in results["results"].items():
        for name, s in by_estimator.items():
            cells = []
            for c in cats:
                pc = s["per_category"].get(c)
                if pc is None:
                    cells.append("–")
                else:
                    rate = "–" if pc["grasp_success_rate"] is None else f"{100 * pc['grasp_success_rate']:.0f}"
                    cells.append(f"{rate} / {100 * pc['declutter_rate']:.0f}")
            lines.append(f"| {recipe} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--estimator", nargs="+", required=True,
                   help="oracle, oracle_prior, oracle_prior_box, centroid, icp, floor or a Self-SRPE checkpoint "
                        "(.pt)")
    p.add_argument("--recipe", nargs="+", default=["packed", "pile"], choices=sorted(RECIPE_IDS))
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--cores", type=int, default=1, help="CPUs to pin the process to (timings are per this many)")
    p.add_argument("--no-gif", action="store_true")
    p.add_argument("--config", nargs=3, action="append", default=[], metavar=("RECIPE", "ESTIMATOR", "YAML"),
                   help="settings file of ESTIMATOR (icp or a checkpoint, as given to --estimator) on RECIPE, as "
                        "`selfsrpe evaluate --estimator-config` takes it; repeatable. The held-out pile evaluation "
                        "runs the networks without their upright term: pile CKPT configs/network_no_upright.yaml")
    p.add_argument("--planner", type=Path, metavar="YAML",
                   help="grasp planner settings (selfsrpe.envs.planner_config.PlannerConfig; any subset of its "
                        "fields), for every estimator but the floor; e.g. configs/planner_unfiltered.yaml")
    p.add_argument("--planner-for", nargs=3, action="append", default=[], metavar=("RECIPE", "ESTIMATOR", "YAML"),
                   help="planner settings of ESTIMATOR (as given to --estimator; not floor) on RECIPE, in place of "
                        "--planner's; repeatable. Each estimator can then run with the planner that suits it, e.g. "
                        "packed CKPT configs/planner_observed.yaml")
    p.add_argument("--attempt-fallbacks", action="store_true",
                   help="when the policy finds no feasible grasp, attempt its fallback instead of ending the round")
    p.add_argument("--resume", action="store_true",
                   help="reuse the rounds kept in OUT/rounds/ by an earlier run with the same settings (each round "
                        "is kept as it finishes); a kept round with other settings is an error")
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error("--rounds must be >= 1")
    for name in args.estimator:
        if name not in (*ORACLE_NAMES, "centroid", "icp", FLOOR) and not Path(name).exists():
            p.error(f"--estimator {name!r}: not {', '.join(ORACLE_NAMES)}, centroid, icp, floor nor an existing "
                    "checkpoint file")
    configs = {}
    for recipe, name, path in args.config:
        if recipe not in args.recipe:
            p.error(f"--config {recipe} {name} {path}: recipe {recipe!r} is not among --recipe {args.recipe}")
        if name not in args.estimator or name in (*ORACLE_NAMES, FLOOR):
            p.error(f"--config {recipe} {name} {path}: {name!r} is not an --estimator that takes settings "
                    "(icp or a checkpoint)")
        if not Path(path).is_file():
            p.error(f"--config {recipe} {name} {path}: no such file")
        configs[(recipe, name)] = path
    from simgen.config import ConfigError
    from selfsrpe.envs.planner_config import PlannerConfig, load_planner_config

    if args.planner is not None and not args.planner.is_file():
        p.error(f"--planner {args.planner}: no such file")
    try:
        planner = load_planner_config(args.planner)
    except ConfigError as exc:
        p.error(f"--planner: {exc}")
    estimator_planners = {}
    for recipe, name, path in args.planner_for:
        if recipe not in args.recipe:
            p.error(f"--planner-for {recipe} {name} {path}: recipe {recipe!r} is not among --recipe {args.recipe}")
        if name not in args.estimator or name == FLOOR:
            p.error(f"--planner-for {recipe} {name} {path}: {name!r} is not an --estimator that plans grasps")
        if not Path(path).is_file():
            p.error(f"--planner-for {recipe} {name} {path}: no such file")
        try:
            estimator_planners[(recipe, name)] = (path, load_planner_config(path))
        except ConfigError as exc:
            p.error(f"--planner-for {recipe} {name}: {exc}")

    def planner_of(recipe: str, name: str) -> tuple[Path | str | None, PlannerConfig]:
        """(its file or None, its settings) of ESTIMATOR on RECIPE: ``--planner-for``, else ``--planner``."""
        return estimator_planners.get((recipe, name), (args.planner, planner))

    cpus = sorted(os.sched_getaffinity(0))[: args.cores]
    os.sched_setaffinity(0, cpus)
    import torch

    torch.set_num_threads(args.cores)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {"protocol": {"rounds": args.rounds, "seed": args.seed, "recipes": args.recipe,
                            "estimators": args.estimator, "cores": len(cpus),
                            "estimator_configs": {f"{r}/{n}": str(c) for (r, n), c in configs.items()},
                            "planner_file": None if args.planner is None else str(args.planner),
                            "planner": planner.to_dict(),
                            "estimator_planner_files": {f"{r}/{n}": str(f) for (r, n), (f, _) in
                                                        estimator_planners.items()},
                            "estimator_planners": {f"{r}/{n}": c.to_dict() for (r, n), (_, c) in
                                                   estimator_planners.items()},
                            "attempt_fallbacks": args.attempt_fallbacks,
                            "env_attempt": dataclasses.asdict(simgen.envs.GraspEnvConfig().attempt)},
               "machine": {"platform": platform.platform(), "processor": platform.processor(),
                           "python": sys.version.split()[0], "torch": torch.__version__}, "results": {}}
    from selfsrpe.envs.estimator_wrapper import resolve_estimator

    total = len(args.recipe) * len(args.estimator) * args.rounds
    with tqdm(total=total, desc="rounds", unit="round") as bar:
        for recipe in args.recipe:
            results["results"][recipe] = {}
            for name in args.estimator:
                estimator = None if name == FLOOR else resolve_estimator(name, config=configs.get((recipe, name)))
                label = estimator_label(name)
                rounds = []
                for r in range(args.rounds):
                    record = r == 0 and not args.no_gif
                    seed = round_seed(args.seed, recipe, r)
                    path, settings = round_path(args.out, recipe, label, r), round_settings(
                        results["protocol"], recipe, name, seed)
                    try:
                        kept = read_round(path, settings) if args.resume else None
                    except ValueError as exc:
                        p.error(str(exc))
                    if kept is None:
                        kept = run_round(RECIPE_IDS[recipe], estimator, name, seed, record, args.attempt_fallbacks,
                                         planner_of(recipe, name)[1])
                        write_round(path, settings, kept)
                    rounds.append(kept)
                    s = rounds[-1]
                    bar.set_postfix_str(f"{recipe}/{label}: {sum(a['outcome'] == 'success' for a in s['attempts'])}"
                                        f"/{len(s['attempts'])} grasps")
                    bar.update()
                    if record and rounds[-1]["frames"]:
                        write_gif(rounds[-1]["frames"], args.out / f"episode_{recipe}_{label}.gif")
                results["results"][recipe][label] = summarise(rounds)
                results["results"][recipe][label]["resumed_rounds"] = sum(bool(r.get("resumed")) for r in rounds)
                planner_file = planner_of(recipe, name)[0]
                results["results"][recipe][label]["planner_file"] = None if planner_file is None else str(planner_file)
                tmp = args.out / "results.json.tmp"  # written after every estimator: nothing lost on a crash
                tmp.write_text(json.dumps(results, indent=1))
                tmp.replace(args.out / "results.json")
    (args.out / "results.md").write_text(markdown(results))
    print(json.dumps({recipe: {name: {k: s[k] for k in ("grasp_success_rate", "declutter_rate", "attempts",
                                                         "objects_placed", "objects_removed")}
                               | {"timing_s": s["timing_s"]} for name, s in by.items()}
                      for recipe, by in results["results"].items()}, indent=1))
    print(f"results: {args.out / 'results.json'}, {args.out / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
