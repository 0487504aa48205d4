"""Training throughput: 1 process x 2 threads against 2 processes (torchrun, DDP/gloo) x 1 thread.

    python scripts/bench_training.py [--data data/train_tabletop] [--config configs/train_reference.yaml]
        [--steps 15] [--warmup 3] [--phase pretrain] [--reference-run out/ref1]

Each case is a short ``selfsrpe train`` run of the configuration's model and batch (its
``observed_per_step + rendered_per_step`` instances per step) for ``warmup + steps`` steps of one
phase, logged every step; the rate counts the ``steps`` steps after the warm-up, from the run's
own ``log.jsonl`` clock (so loading the data is not timed). ``peak_memory_mb`` is the largest
resident set (``getrusage`` in the training process; per process under torchrun).
``minutes_reference_run`` is the ``seconds`` of the last record of a finished reference run's
``log.jsonl`` over 60 (null, with a note, when the run is absent or not finished).

Prints one JSON object. The whole measurement takes minutes on a 2-core CPU with the reference
model: run it while nothing else trains.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def bench_config(config_path: Path, steps: int, phase: str, threads: int):
    """The configuration's model and batch; ``steps`` steps of ``phase`` alone, logged every step."""
    from selfsrpe.training.config import load_training_config

    config = load_training_config(config_path)
    pretrain = dataclasses.replace(config.pretrain, steps=steps if phase == "pretrain" else 0,
                                   warmup_steps=min(config.pretrain.warmup_steps, steps))
    refine = dataclasses.replace(config.refine, steps=steps if phase == "refine" else 0,
                                 warmup_steps=min(config.refine.warmup_steps, steps))
    return dataclasses.replace(config, pretrain=pretrain, refine=refine, log_every=1,
                               checkpoint_every=10 * steps + 1, threads=threads)


def worker(args) -> int:
    """One training process (alone, or one rank under torchrun): train, then write its peak RSS."""
    from selfsrpe.training.trainer import train

    config = bench_config(Path(args.config), args.warmup + args.steps, args.phase, args.threads)
    train([args.data], args.out, config, progress=False)
    rank = int(os.environ.get("RANK", 0))
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    Path(args.rusage_dir, f"rank{rank}.json").write_text(json.dumps({"rank": rank, "max_rss_kb": peak_kb}))
    return 0


def measure(args, processes: int, threads: int, scratch: Path) -> dict:
    out, rusage = scratch / f"run_{processes}p", scratch / f"rusage_{processes}p"
    rusage.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR",
                                                            "MASTER_PORT")}
    env.update(OMP_NUM_THREADS=str(threads), PYOPENGL_PLATFORM=env.get("PYOPENGL_PLATFORM", "egl"))
    script = [str(Path(__file__).resolve()), "--worker", "--data", str(Path(args.data).resolve()), "--out", str(out),
              "--config", str(Path(args.config).resolve()), "--steps", str(args.steps), "--warmup", str(args.warmup), "--phase", args.phase,
              "--threads", str(threads), "--rusage-dir", str(rusage)]
    if processes == 1:
        command = [sys.executable, *script]
    else:
        command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(processes),
                   "--standalone", *script]
    started = time.perf_counter()
    result = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed ({result.returncode}):\n{result.stderr[-4000:]}")
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines() if line.strip()]
    clock = {r["step"]: r["seconds"] for r in records}
    last = args.warmup + args.steps
    timed = clock[last] - clock.get(args.warmup, 0.0)  # steps warmup+1 .. warmup+steps
    config = bench_config(Path(args.config), last, args.phase, threads)
    per_step = config.observed_per_step + config.rendered_per_step
    peaks = [json.loads(p.read_text())["max_rss_kb"] / 1024 for p in sorted(rusage.glob("rank*.json"))]
    return {"processes": processes, "threads_per_process": threads, "instances_per_step": per_step,
            "timed_steps": args.steps, "timed_seconds": round(timed, 3),
            "train_instances_per_s": round(per_step * args.steps / timed, 3) if timed > 0 else None,
            "seconds_per_step": round(timed / args.steps, 3),
            "peak_memory_mb": round(max(peaks), 1), "peak_memory_mb_per_process": [round(p, 1) for p in peaks],
            "wall_seconds_with_startup": round(wall, 1)}


def reference_minutes(run: Path) -> tuple[float | None, str | None]:
    """Minutes of a finished run (its last log record's ``seconds`` / 60), or None and why not."""
    log = run / "log.jsonl"
    if not log.is_file():
        return None, f"{log}: absent (no reference run there)"
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    if not records:
        return None, f"{log}: empty"
    last = records[-1]
    total = None
    try:
        from selfsrpe.training.config import load_training_config

        config_file = run / "config.yaml"
        if config_file.is_file():
            total = load_training_config(config_file).total_steps
    except Exception as error:  # an unreadable config: report the log alone
        return round(last["seconds"] / 60, 2), f"{run}/config.yaml unreadable ({error}); finish not checked"
    if total is not None and last["step"] < total and not (run / "model.pt").is_file():
        return None, (f"{run}: not finished (step {last['step']} of {total} after "
                      f"{last['seconds'] / 60:.1f} min)")
    return round(last["seconds"] / 60, 2), None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="data/train_tabletop")
    parser.add_argument("--config", default="configs/train_reference.yaml")
    parser.add_argument("--steps", type=int, default=15, help="timed steps (after the warm-up)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed steps first")
    parser.add_argument("--phase", choices=("pretrain", "refine"), default="pretrain")
    parser.add_argument("--reference-run", default="out/ref1")
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2],
                        help="process counts to measure; the 2 cores are shared: threads = 2 // processes")
    parser.add_argument("--cores", type=int, default=2, help="threads per process = max(cores // processes, 1)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    parser.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--rusage-dir", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0:
        parser.error("--steps must be >= 1 and --warmup >= 0")
    if args.worker:
        return worker(args)
    if not Path(args.data).is_dir():
        parser.error(f"--data {args.data}: not a folder")
    cases = {}
    with tempfile.TemporaryDirectory(prefix="bench_training_") as scratch:
        for processes in args.processes:
            cases[str(processes)] = measure(args, processes, max(args.cores // processes, 1), Path(scratch))
    minutes, note = reference_minutes(Path(args.reference_run))
    report = {
        "data": args.data, "config": args.config, "phase": args.phase, "warmup_steps": args.warmup,
        "timed_steps": args.steps, "cpu_count": os.cpu_count(),
        "train_instances_per_s": {p: c["train_instances_per_s"] for p, c in cases.items()},
        "threads": {p: {"processes": c["processes"], "threads_per_process": c["threads_per_process"]}
                    for p, c in cases.items()},
        "peak_memory_mb": {p: c["peak_memory_mb"] for p, c in cases.items()},
        "cases": cases,
        "minutes_reference_run": minutes,
    }
    if note:
        report["minutes_reference_run_note"] = note
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
