"""``simgen verify DIR``: is a dataset whole and exactly what its manifest says?

A checking tool, so unlike a trainer it reads the ground truth. It checks

- the manifest: readable, status ``complete``, an entry for every scene asked for, and totals in
  ``statistics`` equal to the sums of the per-scene records;
- every recorded scene: both files present, their sha256 equal to the manifest's, and (when
  both checksums match) observations and ground truth agreeing: the same number of views, the
  instances each view observes equal to the ones ground truth marks observed, with the same
  categories, per-instance arrays of matching lengths, the scene's recorded object and
  observation counts, and an asset file for every instance; colour (``view_{v}/rgb`` uint8
  (H, W, 3) on the depth's grid, ``view_{v}/point_rgb`` uint8 (K, N0, 3) like the points) present
  exactly when the recipe enables it, with those shapes, and each point's colour equal to the
  ``rgb`` pixel it was drawn from;
- that no scene file lies outside the manifest and no partial (``.tmp-*``) file is left;
- the priors: one per category of the recipe, (prior_points, 3) float32, finite.

Every problem names the file at fault. ``scene_file_problems`` (presence and checksums only)
is what ``generate --resume`` runs on the scenes it keeps.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
from tqdm import tqdm

from simgen.dataset import layout
from simgen.dataset.manifest import FORMAT_VERSION, file_sha256, read_manifest, total_statistics

_OBSERVED_KEY = re.compile(r"view_(\d+)/observed")
_PER_INSTANCE_OBSERVATION_KEYS = ("instance_ids", "categories", "points", "normals", "visible_pixels", "bbox_2d")
_PER_INSTANCE_GROUND_TRUTH_KEYS = ("rotations", "translations", "handle_visible", "visible_pixels", "visible_fraction", "observed")


@dataclasses.dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset: the file at fault and what is wrong with it."""

    path: Path
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


@dataclasses.dataclass
class VerifyReport:
    root: Path
    problems: list[Problem]
    scenes_checked: int
    priors_checked: int
    notes: list[str]

    @property
    def ok(self) -> bool:
        return not self.problems

    def text(self) -> str:
        lines = [str(p) for p in self.problems] + [f"note: {n}" for n in self.notes]
        if self.ok:
            lines.append(f"{self.root}: OK ({self.scenes_checked} scenes and {self.priors_checked} priors checked)")
        else:
            bad_files = len({p.path for p in self.problems})
            lines.append(
                f"{self.root}: {len(self.problems)} problem{'s' * (len(self.problems) != 1)} in "
                f"{bad_files} file{'s' * (bad_files != 1)} "
                f"({self.scenes_checked} scenes and {self.priors_checked} priors checked)"
            )
        return "\n".join(lines)


def scene_file_problems(root: Path, index: int, entry: dict) -> list[Problem]:
    """Presence and sha256 of a scene's observation and ground-truth files against its entry."""
    problems = []
    for path, key in ((layout.observation_path(root, index), "observation_sha256"),
                      (layout.ground_truth_path(root, index), "ground_truth_sha256")):
        if not path.is_file():
            problems.append(Problem(path, f"missing (recorded in {layout.MANIFEST})"))
            continue
        actual = file_sha256(path)
        if actual != entry.get(key):
            problems.append(Problem(path, f"checksum mismatch: {layout.MANIFEST} has {entry.get(key)}, the file {actual}"))
    return problems


def _load(path: Path, keys: list[str], problems: list[Problem]) -> dict[str, np.ndarray] | None:
    """The named members of an .npz (all of them when ``keys`` is empty); None if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in keys if k not in data.files]
            if missing:
                problems.append(Problem(path, f"member {missing[0]!r} missing"))
                return None
            return {k: data[k] for k in (keys or data.files)}
    except Exception as exc:  # zip, CRC or format errors: the file is what is at fault
        problems.append(Problem(path, f"unreadable ({type(exc).__name__}: {exc})"))
        return None


_COLOUR_KEYS = ("rgb", "point_rgb")


def colour_problems(obs_path: Path, v: int, data, colour: bool | None) -> list[Problem]:
    """The colour members of view ``v`` of an observation file (``data``: an open npz or a dict).

    ``colour``: whether the recipe enables colour (None: not known, presence is not checked).
    """
    p = f"view_{v}/"
    present = [k for k in _COLOUR_KEYS if p + k in data]
    if colour is not None and bool(present) != colour:
        say = "has" if present else "lacks"
        return [Problem(obs_path, f"{say} {p}rgb/point_rgb, but the recipe's appearance.enabled is {str(colour).lower()}")]
    if not present:
        return []
    if len(present) == 1:
        return [Problem(obs_path, f"has {p}{present[0]} without {p}{({*_COLOUR_KEYS} - {present[0]}).pop()}")]
    rgb, point_rgb, depth, points = data[p + "rgb"], data[p + "point_rgb"], data[p + "depth"], data[p + "points"]
    if rgb.dtype != np.uint8 or rgb.shape != depth.shape + (3,):
        return [Problem(obs_path, f"{p}rgb is {rgb.dtype} {rgb.shape}; expected uint8 {depth.shape + (3,)} (the depth's grid)")]
    if point_rgb.dtype != np.uint8 or point_rgb.shape != points.shape:
        return [Problem(obs_path, f"{p}point_rgb is {point_rgb.dtype} {point_rgb.shape}; expected uint8 {points.shape} "
                                  f"(one colour per point)")]
    if len(points):  # each point's colour is its pixel's: project the points back onto the image
        K = data[p + "intrinsics"].astype(np.float64)
        xyz = points.reshape(-1, 3).astype(np.float64)
        z = np.where(xyz[:, 2] > 0, xyz[:, 2], np.nan)
        u = np.rint(K[0, 0] * xyz[:, 0] / z + K[0, 2])
        v_ = np.rint(K[1, 1] * xyz[:, 1] / z + K[1, 2])
        ok = np.isfinite(u) & np.isfinite(v_) & (u >= 0) & (v_ >= 0) & (u < rgb.shape[1]) & (v_ < rgb.shape[0])
        pixel = rgb[v_[ok].astype(int), u[ok].astype(int)]
        wrong = int(np.count_nonzero((pixel != point_rgb.reshape(-1, 3)[ok]).any(1))) + int(np.count_nonzero(~ok))
        if wrong:
            return [Problem(obs_path, f"{p}point_rgb: {wrong} of {len(xyz)} point colours differ from the {p}rgb "
                                      f"pixel of their point")]
    return []


def scene_consistency_problems(root: Path, index: int, entry: dict | None, views: int | None,
                               asset_seen: dict[str, bool], colour: bool | None = None) -> list[Problem]:
    """Observations against ground truth for one scene (see the module docstring).

    ``entry``: the scene's manifest record (its counts are checked when present); ``views``: the
    recipe's views per scene (None: not checked); ``asset_seen``: asset id -> file present, shared
    across scenes so each asset file is looked at once; ``colour``: the recipe's
    ``appearance.enabled`` (None: colour members checked only when present).
    """
    problems: list[Problem] = []
    obs_path, gt_path = layout.observation_path(root, index), layout.ground_truth_path(root, index)
    obs = _load(obs_path, ["num_views"], problems)
    gt_keys = _load(gt_path, ["instance_ids", "categories", "asset_ids"], problems)
    if obs is None or gt_keys is None:
        return problems
    num_views = int(obs["num_views"])
    with np.load(gt_path, allow_pickle=False) as g:
        gt_views = sorted(int(m[1]) for m in map(_OBSERVED_KEY.fullmatch, g.files) if m)
    if gt_views != list(range(len(gt_views))) or len(gt_views) != num_views:
        problems.append(Problem(obs_path, f"{num_views} views, but {gt_path.name} in {layout.GROUND_TRUTH}/ has {len(gt_views)}"))
        return problems
    if views is not None and num_views != views:
        problems.append(Problem(obs_path, f"{num_views} views, the recipe's camera.views is {views}"))
    gt_ids = gt_keys["instance_ids"]
    gt_category = {int(i): str(c) for i, c in zip(gt_ids, gt_keys["categories"])}
    observed_total = 0
    for v in range(num_views):
        p = f"view_{v}/"
        o = _load(obs_path, [p + k for k in _PER_INSTANCE_OBSERVATION_KEYS], problems)
        t = _load(gt_path, [p + k for k in _PER_INSTANCE_GROUND_TRUTH_KEYS], problems)
        if o is None or t is None:
            continue
        k_obs = len(o[p + "instance_ids"])
        observed_total += k_obs
        for key in _PER_INSTANCE_OBSERVATION_KEYS:
            if len(o[p + key]) != k_obs:
                problems.append(Problem(obs_path, f"{p}{key} has {len(o[p + key])} rows for {k_obs} observed instances"))
        for key in _PER_INSTANCE_GROUND_TRUTH_KEYS:
            if len(t[p + key]) != len(gt_ids):
                problems.append(Problem(gt_path, f"{p}{key} has {len(t[p + key])} rows for {len(gt_ids)} instances"))
        if len(t[p + "observed"]) != len(gt_ids):
            continue
        seen = sorted(int(i) for i in o[p + "instance_ids"])
        marked = sorted(int(i) for i in gt_ids[t[p + "observed"].astype(bool)])
        if seen != marked:
            only_obs = sorted(set(seen) - set(marked))
            only_gt = sorted(set(marked) - set(seen))
            problems.append(Problem(
                obs_path,
                f"view {v}: observes instances {seen}, {gt_path.name} in {layout.GROUND_TRUTH}/ marks {marked} observed"
                + (f" (only in the observations: {only_obs})" if only_obs else "")
                + (f" (only in the ground truth: {only_gt})" if only_gt else ""),
            ))
        with np.load(obs_path, allow_pickle=False) as data:
            problems.extend(colour_problems(obs_path, v, data, colour))
        for i, c in zip(o[p + "instance_ids"], o[p + "categories"]):
            if int(i) in gt_category and gt_category[int(i)] != str(c):
                problems.append(Problem(obs_path, f"view {v}: instance {int(i)} is a {c}, ground truth says {gt_category[int(i)]}"))
    for asset_id in sorted({str(a) for a in gt_keys["asset_ids"]}):
        if asset_id not in asset_seen:
            asset_seen[asset_id] = layout.gt_asset_path(root, asset_id).is_file()
            if not asset_seen[asset_id]:
                problems.append(Problem(layout.gt_asset_path(root, asset_id), f"missing (asset of {gt_path.name})"))
    if entry is not None and "objects" in entry:
        manifest_path = root / layout.MANIFEST
        name = layout.scene_name(index)
        if entry["objects"] != len(gt_ids):
            problems.append(Problem(manifest_path, f"{name} records {entry['objects']} objects, its ground truth holds {len(gt_ids)}"))
        if entry.get("observed_instance_views") != observed_total:
            problems.append(Problem(
                manifest_path,
                f"{name} records {entry.get('observed_instance_views')} observed instance views, its observations hold {observed_total}",
            ))
    return problems


def _prior_problems(root: Path, categories: list[str], points: int | None) -> list[Problem]:
    problems = []
    for category in categories:
        path = layout.prior_path(root, category)
        if not path.is_file():
            problems.append(Problem(path, f"missing (prior of category {category!r})"))
            continue
        try:
            prior = np.load(path, allow_pickle=False)
        except Exception as exc:
            problems.append(Problem(path, f"unreadable ({type(exc).__name__}: {exc})"))
            continue
        if prior.dtype != np.float32 or prior.ndim != 2 or prior.shape[1] != 3 or (points is not None and len(prior) != points):
            problems.append(Problem(path, f"{prior.dtype} {prior.shape}; expected float32 ({points}, 3)"))
        elif not np.isfinite(prior).all():
            problems.append(Problem(path, "holds non-finite values"))
    return problems


def verify_dataset(root: str | Path, progress: bool = False) -> VerifyReport:
    """Check dataset ``root`` in full (see the module docstring); reads every scene file once."""
    root = Path(root)
    manifest_path = root / layout.MANIFEST
    report = VerifyReport(root, [], 0, 0, [])
    try:
        manifest = read_manifest(root)
    except (FileNotFoundError, ValueError) as exc:
        report.problems.append(Problem(manifest_path, str(exc).removeprefix(f"{manifest_path}: ")))
        return report
    problems = report.problems
    try:
        recipe = manifest["recipe"]
        categories = list(recipe["objects"]["categories"])
        views = int(recipe["camera"]["views"])
        prior_points = int(recipe["observation"]["prior_points"])
        colour = bool(recipe.get("appearance", {}).get("enabled", False))  # recipes before colour: off
        num_scenes = int(manifest["num_scenes"])
        scenes: dict = manifest["scenes"]
    except (KeyError, TypeError, ValueError) as exc:
        problems.append(Problem(manifest_path, f"lacks or garbles {exc}; not a simgen manifest"))
        return report

    for tmp in sorted(root.rglob(".tmp-*")):
        problems.append(Problem(tmp, "partial file of an interrupted write (generate --resume removes it)"))
    if manifest.get("status") != "complete":
        problems.append(Problem(manifest_path, f"status {manifest.get('status')!r}: generation did not finish "
                                               f"(complete it with simgen generate ... --resume)"))
    for i in range(num_scenes):
        if layout.scene_name(i) not in scenes:
            problems.append(Problem(layout.observation_path(root, i), f"scene {i} of {num_scenes} is not recorded in {layout.MANIFEST}"))
    for sub in (layout.OBSERVATIONS, layout.GROUND_TRUTH):
        for path in sorted((root / sub).glob("scene_*.npz")):
            if path.stem not in scenes:
                problems.append(Problem(path, f"not recorded in {layout.MANIFEST}"))

    asset_seen: dict[str, bool] = {}
    for name in tqdm(sorted(scenes), desc=f"verifying {root.name}", unit="scene", disable=not progress, leave=False):
        index = layout.scene_index(name)
        entry = scenes[name]
        file_problems = scene_file_problems(root, index, entry)
        problems.extend(file_problems)
        if not file_problems:  # a bad file is named once; compare contents only of intact files
            problems.extend(scene_consistency_problems(root, index, entry, views, asset_seen, colour))
        report.scenes_checked += 1

    if manifest["format_version"] == FORMAT_VERSION:
        totals = total_statistics(manifest)
        recorded = manifest.get("statistics", {})
        for key in ("scenes", "objects", "observed_instance_views", "rejections"):
            if recorded.get(key) != totals[key]:
                problems.append(Problem(manifest_path, f"statistics.{key} is {recorded.get(key)!r}, the scenes it records sum to {totals[key]!r}"))
    else:
        report.notes.append(f"format_version {manifest['format_version']}: no per-scene statistics, totals not checked")

    problems.extend(_prior_problems(root, categories, prior_points))
    report.priors_checked = len(categories)
    return report
