"""How far the simulator's collision hulls stick out of the rendered meshes, per collision detail.

For every concave asset of the grasping env's pool (the convex ones collide with their exact
convex hull), samples the surface of its collision hulls (``simgen.collision``, at each detail
of ``--detail``) and measures how far each sample lies outside the mesh, in millimetres at the
asset's metric size. Prints JSON: per detail and category, the medians over assets of the p95
and of the largest excess, the worst asset, the hulls' vertex count, and how many assets.

    python scripts/hull_fidelity.py [--detail standard fine] [--samples 2000] [--cache-dir DIR]

Hulls missing from the cache are computed (fine ones take 3-18 s each).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import trimesh
from tqdm import tqdm

from simgen.collision import COLLISION_DETAILS, collision_mesh_path, is_convex_enough


def excess_mm(asset, path: Path, samples: int, seed: int) -> np.ndarray:
    """(samples,) mm by which sampled points of the hull surface in ``path`` lie outside the mesh."""
    hulls = trimesh.load(path, force="mesh", process=False)
    points, _ = trimesh.sample.sample_surface(hulls, samples, seed=seed)
    inside = trimesh.proximity.signed_distance(asset.mesh, points)  # > 0 inside
    return np.maximum(-inside, 0.0) * asset.metric_scale * 1000.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--detail", nargs="+", default=list(COLLISION_DETAILS), choices=COLLISION_DETAILS)
    p.add_argument("--samples", type=int, default=2000, help="hull-surface samples per asset")
    p.add_argument("--cache-dir", type=Path, default=None)
    args = p.parse_args(argv)
    import gymnasium

    import simgen.envs  # noqa: F401  (registers the ids)

    env = gymnasium.make("simgen/PackedGrasp-v0")
    assets = [a for a in env.unwrapped.pool.all_assets() if not is_convex_enough(a.mesh)]
    env.close()
    report = {"samples_per_asset": args.samples, "concave_assets": len(assets), "details": {}}
    for detail in args.detail:
        rows: dict[str, list] = {}
        for index, asset in enumerate(tqdm(assets, desc=detail, unit="asset")):
            path = collision_mesh_path(asset, args.cache_dir, detail)
            out = excess_mm(asset, path, args.samples, seed=index)
            vertices = len(trimesh.load(path, force="mesh", process=False).vertices)
            rows.setdefault(asset.category, []).append((float(np.quantile(out, 0.95)), float(out.max()), vertices,
                                                        asset.asset_id))
        report["details"][detail] = {
            category: {
                "assets": len(r),
                "p95_excess_mm_median": round(float(np.median([x[0] for x in r])), 2),
                "max_excess_mm_median": round(float(np.median([x[1] for x in r])), 2),
                "worst_asset": max(r, key=lambda x: x[1])[3],
                "worst_asset_max_excess_mm": round(max(x[1] for x in r), 2),
                "hull_vertices_median": int(np.median([x[2] for x in r])),
            }
            for category, r in sorted(rows.items())
        }
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
