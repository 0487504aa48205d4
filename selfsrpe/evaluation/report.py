"""Markdown rendering of the headline metrics."""

from __future__ import annotations

COLUMNS = ("iou25", "iou50", "iou75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm", "chamfer")
HEADERS = ("IoU25", "IoU50", "IoU75", "5°2cm", "5°5cm", "10°2cm", "10°5cm", "10°10cm", "CD (×10⁻³)")


def headline_markdown(metrics: dict) -> str:
    """A table: one row per category and the mean of ``metrics["protocol"]``, then the mean of every
    other protocol in ``metrics["protocols"]``, each labelled; AP in percent, Chamfer x 1e3."""
    lines = [
        f"### {metrics['estimator']} on {metrics['dataset']} ({metrics['scenes']} scenes, {metrics['objects']} objects, "
        f"{metrics['seconds_per_object'] * 1000:.1f} ms per object)",
        "",
        "| category | " + " | ".join(HEADERS) + " |",
        "|---" * (len(HEADERS) + 1) + "|",
    ]
    protocol = metrics.get("protocol", "corrected")
    rows = list(metrics["per_category"].items()) + [(f"**mean ({protocol})**", metrics["mean"])]
    # The other protocol's mean, labelled, so that neither headline is taken for the other.
    for name, other in metrics.get("protocols", {}).items():
        if name != protocol:
            rows.append((f"mean ({name})", other["mean"]))
    for name, row in rows:
        cells = []
        for key in COLUMNS:
            value = row.get(key)
            cells.append("–" if value is None or value != value else (f"{value:.2f}" if key == "chamfer" else f"{value:.1f}"))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"AP in percent; categories and **mean ({protocol})** under the `{protocol}` protocol. "
                 "CD: " + metrics["chamfer_units"] + ".")
    for name, other in metrics.get("protocols", {}).items():
        lines.append(f"- `{name}` — {other['description']}.")
    if "dataset_manifest_sha256" in metrics:
        record = metrics["estimator_record"]
        software = metrics["software"]
        lines.append("")
        lines.append(f"Estimator `{record['class']}`, seed {record['seed']}, configuration in metrics.json; dataset "
                     f"manifest sha256 `{metrics['dataset_manifest_sha256'][:16]}`; torch {software.get('torch')}, "
                     f"selfsrpe source `{software.get('selfsrpe-source')}`, simgen source "
                     f"`{software.get('simgen-source')}`.")
    return "\n".join(lines) + "\n"
