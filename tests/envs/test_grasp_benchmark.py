"""scripts/grasp_benchmark.py end to end on one small round: the files, the rates and their counts."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def test_benchmark_writes_consistent_results(tmp_path):
    out = tmp_path / "bench"
    cmd = [sys.executable, str(REPO / "scripts" / "grasp_benchmark.py"), "--estimator", "oracle", "floor",
           "--recipe", "tabletop", "--rounds", "1", "--seed", "3", "--out", str(out),
           "--planner-for", "tabletop", "oracle", str(REPO / "configs" / "planner_observed.yaml")]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert set(results["results"]["tabletop"]) == {"oracle", "floor"}
    for name, s in results["results"]["tabletop"].items():
        attempts = s["episodes"][0]["attempts"]
        assert s["attempts"] == len(attempts)
        assert s["successes"] == sum(a["outcome"] == "success" for a in attempts)
        if s["attempts"]:
            assert s["grasp_success_rate"] == s["successes"] / s["attempts"]
            low, high = s["grasp_success_ci95"]
            assert 0 <= low <= s["grasp_success_rate"] <= high <= 1
        else:
            assert s["grasp_success_ci95"] is None
        assert s["declutter_ci95"][0] <= s["declutter_rate"] <= s["declutter_ci95"][1]
        assert s["declutter_rate"] == s["objects_removed"] / s["objects_placed"]
        assert s["objects_removed"] == s["successes"]
        assert sum(c["placed"] for c in s["per_category"].values()) == s["objects_placed"]
        assert (out / f"episode_tabletop_{name}.gif").stat().st_size > 1000
        for a in attempts:  # a step is its parts: the attempt's motions, the settling, the observation
            parts = a["env_attempt_motion_s"] + a["env_settle_s"] + a["env_observe_s"]
            assert 0 < parts <= a["env_step_s"] and a["settle_steps"] >= 24
        if s["attempts"]:
            assert s["timing_s"]["env_settle_p95"] >= s["timing_s"]["env_settle_median"] > 0
    # the oracle's pose errors are those of the truth itself
    for a in results["results"]["tabletop"]["oracle"]["episodes"][0]["attempts"]:
        assert a["rotation_error_deg"] < 1e-3 and a["translation_error_cm"] < 1e-4
    assert "| tabletop | oracle |" in (out / "results.md").read_text()
    # the planner's settings are recorded (the defaults here)
    from selfsrpe.envs.planner_config import PlannerConfig

    from selfsrpe.envs.planner_config import load_planner_config

    assert results["protocol"]["planner_file"] is None
    assert results["protocol"]["planner"] == json.loads(json.dumps(PlannerConfig().to_dict()))
    # --planner-for: the oracle's own planner, recorded in the protocol, its results and its kept rounds
    observed = json.loads(json.dumps(load_planner_config(REPO / "configs" / "planner_observed.yaml").to_dict()))
    assert observed != results["protocol"]["planner"]
    assert results["protocol"]["estimator_planners"] == {"tabletop/oracle": observed}
    assert results["results"]["tabletop"]["oracle"]["planner_file"].endswith("planner_observed.yaml")
    assert results["results"]["tabletop"]["floor"]["planner_file"] is None
    kept = json.loads((out / "rounds" / "tabletop" / "oracle" / "round_000.json").read_text())
    assert kept["settings"]["planner"] == observed


def _benchmark_main():
    """scripts/grasp_benchmark.py's ``main``, imported in this process (its checks run before it pins CPUs)."""
    spec = importlib.util.spec_from_file_location("grasp_benchmark_script", REPO / "scripts" / "grasp_benchmark.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_estimator_configs_are_checked_before_any_round(tmp_path, capsys, monkeypatch):
    main = _benchmark_main()

    def past_the_checks(*args):
        raise AssertionError("the benchmark went past its checks (it pins its CPUs next)")

    monkeypatch.setattr(os, "sched_setaffinity", past_the_checks)
    base = ["--estimator", "oracle", "icp", "--recipe", "tabletop", "--rounds", "1", "--out", str(tmp_path / "bench")]
    config = REPO / "configs" / "icp_ray_alignment.yaml"
    typo = tmp_path / "planner.yaml"
    typo.write_text("grasp_set: {min_antipodl: 0.7}\n")
    out_of_range = tmp_path / "planner_range.yaml"
    out_of_range.write_text("grasp_set: {min_antipodal: 1.5}\n")
    cases = [(["--config", "pile", "icp", str(config)], "recipe 'pile' is not among --recipe"),
             (["--config", "tabletop", "oracle", str(config)], "'oracle' is not an --estimator that takes settings"),
             (["--config", "tabletop", "centroid", str(config)], "'centroid' is not an --estimator"),
             (["--config", "tabletop", "icp", str(tmp_path / "missing.yaml")], "no such file"),
             (["--planner", str(tmp_path / "missing.yaml")], "no such file"),
             (["--planner", str(typo)], "unknown key 'min_antipodl'"),
             (["--planner", str(out_of_range)], "min_antipodal: must lie in [0, 1]"),
             (["--planner-for", "pile", "oracle", str(config)], "recipe 'pile' is not among --recipe"),
             (["--planner-for", "tabletop", "floor", str(config)], "'floor' is not an --estimator that plans"),
             (["--planner-for", "tabletop", "icp", str(tmp_path / "missing.yaml")], "no such file"),
             (["--planner-for", "tabletop", "icp", str(typo)], "unknown key 'min_antipodl'")]
    for bad, message in cases:
        with pytest.raises(SystemExit) as exit_info:
            main(base + bad)
        stderr = capsys.readouterr().err
        assert exit_info.value.code == 2 and message in stderr, (bad, stderr[-1000:])
    assert not (tmp_path / "bench").exists()


def test_resume_reuses_kept_rounds_and_refuses_other_settings(tmp_path):
    out = tmp_path / "bench"
    base = [sys.executable, str(REPO / "scripts" / "grasp_benchmark.py"), "--estimator", "floor", "--recipe", "tabletop",
            "--seed", "5", "--out", str(out), "--no-gif"]
    first = subprocess.run(base + ["--rounds", "1"], capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    kept = out / "rounds" / "tabletop" / "floor" / "round_000.json"
    before = json.loads(kept.read_text())
    one = json.loads((out / "results.json").read_text())["results"]["tabletop"]["floor"]
    assert one["resumed_rounds"] == 0 and before["settings"]["reset_seed"] == one["episodes"][0]["seed"]

    more = subprocess.run(base + ["--rounds", "2", "--resume"], capture_output=True, text=True, timeout=600)
    assert more.returncode == 0, more.stderr[-2000:]
    two = json.loads((out / "results.json").read_text())["results"]["tabletop"]["floor"]
    assert two["rounds"] == 2 and two["resumed_rounds"] == 1
    assert json.loads(kept.read_text()) == before  # round 0 was read back, not run again
    assert two["episodes"][0]["attempts"] == one["episodes"][0]["attempts"]
    assert (out / "rounds" / "tabletop" / "floor" / "round_001.json").is_file()

    # the same files under another fallback rule are refused, naming the file
    other = subprocess.run(base + ["--rounds", "1", "--resume", "--attempt-fallbacks"], capture_output=True, text=True,
                           timeout=600)
    assert other.returncode == 2 and "round_000.json" in other.stderr and "attempt_fallbacks" in other.stderr
    # a round kept before the env recorded its attempt settings (before freezing far objects) is refused
    assert before["settings"]["env_attempt"]["freeze_margin"] == 0.05
    stale = json.loads(kept.read_text())
    del stale["settings"]["env_attempt"]
    kept.write_text(json.dumps(stale))
    older = subprocess.run(base + ["--rounds", "1", "--resume"], capture_output=True, text=True, timeout=600)
    assert older.returncode == 2 and "env_attempt" in older.stderr


def test_attempt_bench_pairs_the_same_grasps_with_and_without_freezing(tmp_path):
    out = tmp_path / "attempt.json"
    cmd = [sys.executable, str(REPO / "scripts" / "bench_grasp_attempt.py"), "--recipe", "tabletop",
           "--rounds", "1", "--seed", "3", "--json", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    report = json.loads(out.read_text())
    assert json.loads(run.stdout) == report
    s = report["recipes"]["tabletop"]
    n = s["paired_attempts"]
    assert n >= 1 and report["all"]["paired_attempts"] == n
    assert s["outcome_agreement"] == (n - len(s["disagreements"])) / n
    for side in ("full", "frozen"):
        assert s["env_step_s"][side]["n"] == n and s["env_step_s"][side]["median"] > 0
        assert 0 < s["attempt_motion_s"][side]["median"] <= s["env_step_s"][side]["max"]
        assert 0 <= s["successes"][side] <= n
    # the frozen env froze objects, never more than the table held
    assert 0 < s["frozen_objects"]["max"] <= s["objects_on_table"]["max"]
    assert report["settings"]["margin_m"] == 0.05
