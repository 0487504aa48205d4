"""Run an estimator over a dataset and score it: the one place, with ``oracle``, that reads
ground truth. Writes ``metrics.json``, ``metrics.md``, mAP curve plots and scene overlays.

``metrics.json`` records the ``protocol`` its ``mean`` / ``per_category`` follow (``corrected``, the
default, or ``nocs``, the reference implementations number for number) and, under ``protocols``,
the headline of both, so that a table can never be read as the other protocol's.

``metrics.json`` also records what the figures came from (``selfsrpe.evaluation.provenance``):
``estimator_record`` (name, class, seed, configuration), ``software`` (versions and source
digests), ``dataset_format``, ``dataset_manifest_sha256`` (for an imported NOCS / BOP dataset,
which has no manifest: ``simgen.dataset.formats.dataset_digest``) and the evaluated ``scene_indices``.

Only observed instances (those present in the observations, i.e. detected) are scored: the
estimators receive the detections, as in the NOCS protocol where a detector's masks are given.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from selfsrpe.evaluation import average_precision as ap
from selfsrpe.evaluation.figures import draw_scene_overlay, plot_ap_curves
from selfsrpe.evaluation.provenance import estimator_record, software_versions
from selfsrpe.evaluation.errors import chamfer_distance, relative_scale_error, rotation_error_deg, translation_error_cm
from selfsrpe.evaluation.report import headline_markdown
from simgen.dataset.formats import dataset_digest, open_observations, resolve_format
from simgen.dataset.formats_truth import open_ground_truth

HEADLINE_KEYS = ("iou25", "iou50", "iou75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm")
#: How reports name each protocol (metrics.json ``protocols[name]["description"]``, metrics.md).
PROTOCOL_LABELS = {
    "corrected": "corrected: exact oriented-box IoU for IoU APs and the IoU-0.1 pose pre-match, ties in input order",
    "nocs": "nocs: NOCS/SPD reference code number for number (legacy IoU, argsort()[::-1] ties, float32 IoU); "
            "comparable with published tables",
}
#: Chamfer distances are reported x 1e3 (NOCS-normalised units), as in the shape tables of SPD/SGPA.
CHAMFER_FACTOR = 1e3


@dataclasses.dataclass
class EvaluationResult:
    metrics: dict
    report_dir: Path


def evaluate_estimator(estimator, data_dir: str | Path, out_dir: str | Path, max_scenes: int | None = None,
                       overlay_scenes: int = 3, progress: bool = True, protocol: str = "corrected",
                       data_format: str | None = None, import_seed: int | None = None) -> EvaluationResult:
    """Score ``estimator`` on the dataset in ``data_dir``; write the report into ``out_dir``.

    ``protocol`` (:data:`selfsrpe.evaluation.average_precision.PROTOCOLS`) selects the protocol of
    ``mean``, ``per_category`` and the curves; both protocols' headlines are computed and reported.
    ``data_format``: ``native``, ``nocs`` or ``bop`` (``simgen.dataset.formats``; detected when
    None); ``import_seed``: the point draw's seed of an import without sidecar (default 0).
    """
    if protocol not in ap.PROTOCOLS:
        raise ValueError(f"protocol must be one of {', '.join(ap.PROTOCOLS)}, got {protocol!r}")
    data_dir, out_dir = Path(data_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data_format = resolve_format(data_dir, data_format)
    observations = open_observations(data_dir, data_format, seed=import_seed)
    dataset_hash = dataset_digest(data_dir, observations)
    truth = open_ground_truth(data_dir, data_format, observations=observations, seed=import_seed)
    priors = observations.priors()
    indices = observations.indices[:max_scenes] if max_scenes else observations.indices

    gt_views, pred_views = [], []
    per_instance = collections.defaultdict(lambda: collections.defaultdict(list))
    seconds, objects = 0.0, 0
    overlays = []
    for n, index in enumerate(tqdm(indices, desc=f"evaluating {estimator.name}", unit="scene", disable=not progress)):
        scene = observations.scene(index)
        t0 = time.perf_counter()
        estimates = estimator.estimate(scene, priors)
        seconds += time.perf_counter() - t0
        for v, (view, preds) in enumerate(zip(scene.views, estimates)):
            objects += len(view.instance_ids)
            observed = [g for g in truth.view(index, v) if g.observed]
            gt_views.append(observed)
            pred_views.append(preds)
            by_id = {g.instance_id: g for g in observed}
            gt_shapes = {g.instance_id: truth.asset(g.asset_id).dense_points for g in observed}
            for p in preds:
                g = by_id.get(p.instance_id)
                if g is None:
                    continue
                stats = per_instance[g.category]
                stats["rotation_deg"].append(rotation_error_deg(p.rotation, g.rotation, g.symmetric_about_y))
                stats["translation_cm"].append(translation_error_cm(p.translation, g.translation))
                stats["scale_rel"].append(relative_scale_error(p.scale, g.scale))
                stats["chamfer"].append(chamfer_distance(p.shape, gt_shapes[g.instance_id]) * CHAMFER_FACTOR)
            if n < overlay_scenes and v == 0:
                overlays.append(draw_scene_overlay(
                    view.depth, view.intrinsics, preds, observed, out_dir / f"scene_{index:06d}_boxes.png",
                    f"{estimator.name}: scene {index}", gt_shapes))

    results = {name: ap.evaluate(gt_views, pred_views, protocol=name) for name in ap.PROTOCOLS}
    result = results[protocol]
    headline = result.headline()
    categories = [c for c in headline if c != "mean"]
    protocols = {}
    for name, r in results.items():
        h = r.headline()
        protocols[name] = {"description": PROTOCOL_LABELS[name], "mean": dict(h["mean"]),
                           "per_category": {c: dict(v) for c, v in h.items() if c != "mean"}}
    metrics = {
        "estimator": estimator.name,
        "estimator_record": estimator_record(estimator),
        "seed": estimator_record(estimator)["seed"],
        "software": software_versions(),
        "dataset": str(data_dir),
        "dataset_format": data_format,
        "dataset_manifest_sha256": dataset_hash,
        "scenes": len(indices),
        "scene_indices": [int(i) for i in indices],
        "objects": objects,
        "seconds_per_object": seconds / max(objects, 1),
        "protocol": protocol,
        "protocols": protocols,
        "mean": dict(headline["mean"]),
        "per_category": {c: dict(headline[c]) for c in categories},
        "median_errors": {},
        "chamfer_units": "mean squared NN distance both ways, summed, NOCS units, x 1e-3",
    }
    chamfer_all = []
    for c in categories:
        s = per_instance.get(c, {})
        if s:
            metrics["per_category"][c]["chamfer"] = float(np.mean(s["chamfer"]))
            chamfer_all.append(metrics["per_category"][c]["chamfer"])
            metrics["median_errors"][c] = {k: float(np.median(v)) for k, v in s.items() if k != "chamfer"}
    metrics["mean"]["chamfer"] = float(np.mean(chamfer_all)) if chamfer_all else float("nan")

    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1, sort_keys=True))
    (out_dir / "metrics.md").write_text(headline_markdown(metrics))
    thresholds, curves = result.curves()
    plot_ap_curves(thresholds, curves, out_dir / "map_curves.png",
                   f"{estimator.name} on {data_dir.name} ({protocol} protocol)")
    return EvaluationResult(metrics, out_dir)
