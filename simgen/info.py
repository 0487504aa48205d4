"""``simgen info``: a short summary of a dataset from its manifest and observation files."""

from __future__ import annotations

import collections
from pathlib import Path

from simgen.dataset import layout
from simgen.dataset.observation_reader import ObservationReader


def dataset_info(root: str | Path) -> str:
    reader = ObservationReader(root)
    m = reader.manifest
    recipe = m["recipe"]
    per_category: collections.Counter = collections.Counter()
    views = instances = 0
    for i in reader.indices:
        for v in reader.scene(i).views:
            views += 1
            instances += len(v.instance_ids)
            per_category.update(str(c) for c in v.categories)
    stats = m.get("statistics", {})
    has_gt = (Path(root) / layout.GROUND_TRUTH).is_dir()
    lines = [
        f"dataset {root}: {len(reader)} / {m['num_scenes']} scenes ({m['status']}), recipe {recipe['name']!r}, seed {m['seed']}",
        f"  views: {views}, observed instances: {instances} ({instances / max(views, 1):.1f} per view)",
        "  per category: " + ", ".join(f"{c} {per_category[c]}" for c in reader.categories),
        f"  sensor: {recipe['sensor']['depth_model']}, mask noise {recipe['sensor']['mask_noise_max_pixels']} px, "
        f"{recipe['camera']['width']}x{recipe['camera']['height']}, {recipe['observation']['points_per_instance']} points per instance",
        f"  rejected draws: {stats.get('rejections', {}) or 'none'}",
        f"  ground truth: {'present' if has_gt else 'absent'}; priors: {', '.join(reader.categories)}",
        f"  software: " + ", ".join(f"{k} {v}" for k, v in sorted(m["software"].items())),
    ]
    runs = m.get("runs", [])
    for k, run in enumerate(runs):
        end = f"finished {run['finished']}" if run.get("finished") else ("failed: " + run["error"] if run.get("error") else "killed or still running")
        changed = {key: v for key, v in run.get("software", {}).items() if m["software"].get(key) != v}
        lines.append(
            f"  run {k}: started {run['started']}, {end}, wrote {len(run.get('scenes_written', []))} scenes"
            + (f", rewrote {len(run['scenes_rewritten'])} bad ones" if run.get("scenes_rewritten") else "")
            + (f"; software differs: " + ", ".join(f"{key} {v}" for key, v in sorted(changed.items())) if changed else "")
        )
    return "\n".join(lines)
