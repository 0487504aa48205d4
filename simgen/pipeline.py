"""One scene, end to end: draw -> settle -> render -> sensor -> observations + ground truth.

``SceneGenerator`` lives in one worker process: it owns a physics world and a renderer and
turns a scene index into two dicts of arrays (observations and ground truth) ready to write.
Everything random comes from the scene's own generators: ``SeedSequence([dataset_seed,
scene_index])`` for layout, physics draws and cameras, and ``SeedSequence([dataset_seed,
scene_index, view])`` (spawned into sensor noise and point draw) for each view, and, when the
recipe enables colour, ``SeedSequence([dataset_seed, scene_index, APPEARANCE_STREAM])`` for
materials and lights (``simgen.appearance``), a stream no other draw shares: colour on or off,
the layout, cameras, depth and points are the same. Each scene is settled in a fresh physics world. So the result does not depend on which worker made it, in
what order, or which scenes came before.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from pathlib import Path

import numpy as np

from simgen import Y_SYMMETRIC_CATEGORIES
from simgen.appearance import appearance_rng, draw_appearance
from simgen.assets.base import PART_HANDLE
from simgen.assets.library import AssetPool
from simgen.camera import Intrinsics, sample_camera_to_world
from simgen.observations import extract_instances
from simgen.physics import SceneSettler
from simgen.placement import PlacementError, place_objects
from simgen.recipe import Recipe
from simgen.render import DepthRenderer
from simgen.scene import Scene, SceneObject
from simgen.sensors import apply_depth_model, apply_mask_noise
from simgen.transforms import invert

REJECT_PLACEMENT = "placement"


class SceneRejected(RuntimeError):
    """No acceptable scene after ``physics.max_attempts`` draws."""


def symmetry_label(category: str) -> str:
    """'y' (symmetric about NOCS y), 'y_unless_handle_visible' (mug) or 'none'."""
    if category in Y_SYMMETRIC_CATEGORIES:
        return "y"
    if category == "mug":
        return "y_unless_handle_visible"
    return "none"


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The scene's generator: layout, physics draws and cameras."""
    return np.random.default_rng(np.random.SeedSequence([seed, index]))


def view_rngs(seed: int, index: int, view: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(sensor noise, point draw) generators of one view, independent of every other view."""
    sensor, points = np.random.SeedSequence([seed, index, view]).spawn(2)
    return np.random.default_rng(sensor), np.random.default_rng(points)


@dataclasses.dataclass
class SceneResult:
    index: int
    observation: dict[str, np.ndarray]
    ground_truth: dict[str, np.ndarray]
    rejections: dict[str, int]
    stage_seconds: dict[str, float]
    num_objects: int
    num_observed: int


class SceneGenerator:
    """Makes scenes of one recipe from one asset pool (one instance per worker process)."""

    def __init__(self, recipe: Recipe, pool: AssetPool, seed: int, cache_dir: Path | None = None,
                 renderer: str = "pyrender"):
        """``renderer="tiny"`` swaps in PyBullet's TinyRenderer (benchmarks only: no part ids)."""
        self.recipe = recipe
        self.pool = pool
        self.seed = seed
        cam = recipe.camera
        self.intrinsics = Intrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
        self.physics = SceneSettler(recipe.table, recipe.physics, cache_dir)
        if renderer == "pyrender":
            self.renderer = DepthRenderer(self.intrinsics, recipe.table, cam.znear, cam.zfar)
        elif renderer == "tiny":
            from simgen.render_tiny import TinyDepthRenderer

            if recipe.appearance.enabled:
                raise ValueError("renderer 'tiny' renders no colour; set appearance.enabled: false in the recipe "
                                 "or use renderer 'pyrender'")
            self.renderer = TinyDepthRenderer(self.intrinsics, recipe.table, cam.znear, cam.zfar)
        else:
            raise ValueError(f"unknown renderer {renderer!r}; accepted: pyrender, tiny")
        categories = recipe.objects.categories
        weights = np.array([(recipe.objects.category_weights or {}).get(c, 1.0) for c in categories], float)
        if weights.sum() <= 0:
            raise ValueError("objects.category_weights are all zero")
        self._categories = categories
        self._category_p = weights / weights.sum()

    def close(self) -> None:
        self.renderer.close()

    def draw_objects(self, rng: np.random.Generator) -> list[SceneObject]:
        """Pick categories and instances (no two identical instances in one scene when possible)."""
        n = int(rng.integers(self.recipe.objects.count[0], self.recipe.objects.count[1] + 1))
        cats = rng.choice(len(self._categories), size=n, p=self._category_p)
        used: set[str] = set()
        objects = []
        for k, ci in enumerate(cats):
            candidates = self.pool.by_category[self._categories[ci]]
            fresh = [a for a in candidates if a.asset_id not in used] or candidates
            asset = fresh[int(rng.integers(len(fresh)))]
            used.add(asset.asset_id)
            objects.append(SceneObject(k + 1, asset, np.eye(4)))
        return objects

    def settle_scene(self, index: int, rng: np.random.Generator, rejections: collections.Counter) -> Scene:
        """Draw and settle until a scene passes the physics checks (counts rejections by reason)."""
        for _ in range(self.recipe.physics.max_attempts):
            objects = self.draw_objects(rng)
            try:
                poses = place_objects([o.asset for o in objects], self.recipe.placement, rng)
            except PlacementError:
                rejections[REJECT_PLACEMENT] += 1
                continue
            for o, pose in zip(objects, poses):
                o.nocs_to_world = pose
            result = self.physics.settle(objects)
            if result.rejection is not None:
                rejections[result.rejection] += 1
                continue
            for o, pose in zip(objects, result.poses):
                o.nocs_to_world = pose
            return Scene(index, objects)
        raise SceneRejected(
            f"scene {index}: no acceptable layout in {self.recipe.physics.max_attempts} attempts "
            f"(rejections: {dict(rejections)}); loosen the recipe (fewer objects, larger region)"
        )

    def generate(self, index: int) -> SceneResult:
        rng = scene_rng(self.seed, index)
        recipe, cam, obs_cfg = self.recipe, self.recipe.camera, self.recipe.observation
        timing = collections.Counter()
        rejections: collections.Counter = collections.Counter()

        t0 = time.perf_counter()
        scene = self.settle_scene(index, rng, rejections)
        target = np.zeros(3)
        scene.camera_to_world = [
            sample_camera_to_world(rng, cam.distance, cam.elevation, cam.azimuth, cam.look_at_jitter, target)
            for _ in range(cam.views)
        ]
        timing["physics"] += time.perf_counter() - t0
        appearance = None
        if recipe.appearance.enabled:
            appearance = draw_appearance(recipe.appearance, scene, appearance_rng(self.seed, index))

        K = self.intrinsics.matrix
        categories = {o.instance_id: o.category for o in scene.objects}
        obs: dict[str, np.ndarray] = {"num_views": np.int32(cam.views)}
        gt = _scene_ground_truth(scene)
        num_observed = 0
        for v, cam_to_world in enumerate(scene.camera_to_world):
            t0 = time.perf_counter()
            if appearance is None:
                view = self.renderer.render(scene, cam_to_world, amodal=True)
            else:
                view = self.renderer.render(scene, cam_to_world, amodal=True, appearance=appearance)
            timing["render"] += time.perf_counter() - t0

            t0 = time.perf_counter()
            sensor_rng, points_rng = view_rngs(self.seed, index, v)
            depth = apply_depth_model(view.depth, recipe.sensor, sensor_rng)
            mask = apply_mask_noise(view.instance_ids, view.depth, recipe.sensor.mask_noise_max_pixels, sensor_rng)
            instances = extract_instances(
                depth, mask, K, categories, obs_cfg.points_per_instance, obs_cfg.min_visible_pixels, points_rng,
                rgb=view.rgb,
            )
            timing["clouds"] += time.perf_counter() - t0
            num_observed += len(instances)

            p = f"view_{v}/"
            obs[p + "depth"] = depth
            obs[p + "intrinsics"] = K
            obs[p + "camera_to_world"] = cam_to_world.astype(np.float32)
            obs[p + "instance_mask"] = mask
            obs[p + "instance_ids"] = np.array([i.instance_id for i in instances], dtype=np.int32)
            obs[p + "categories"] = np.array([i.category for i in instances], dtype="<U16")
            n0 = obs_cfg.points_per_instance
            obs[p + "points"] = np.stack([i.points for i in instances]) if instances else np.zeros((0, n0, 3), np.float32)
            obs[p + "normals"] = np.stack([i.normals for i in instances]) if instances else np.zeros((0, n0, 3), np.float32)
            obs[p + "visible_pixels"] = np.array([i.visible_pixels for i in instances], dtype=np.int32)
            obs[p + "bbox_2d"] = np.array([i.bbox_2d for i in instances], dtype=np.int32).reshape(-1, 4)
            if view.rgb is not None:
                obs[p + "rgb"] = view.rgb
                obs[p + "point_rgb"] = (np.stack([i.colours for i in instances]) if instances
                                        else np.zeros((0, n0, 3), np.uint8))
            gt.update(_view_ground_truth(scene, v, cam_to_world, view, {i.instance_id for i in instances}, obs_cfg))
        return SceneResult(index, obs, gt, dict(rejections), dict(timing), len(scene.objects), num_observed)


def _scene_ground_truth(scene: Scene) -> dict[str, np.ndarray]:
    objs = scene.objects
    return {
        "instance_ids": np.array([o.instance_id for o in objs], dtype=np.int32),
        "categories": np.array([o.category for o in objs], dtype="<U16"),
        "asset_ids": np.array([o.asset.asset_id for o in objs], dtype="<U64"),
        "scales": np.array([o.scale for o in objs], dtype=np.float32),
        "sizes": np.stack([o.asset.size for o in objs]).astype(np.float32),
        "nocs_to_world": np.stack([o.nocs_to_world for o in objs]).astype(np.float32),
        "symmetry": np.array([symmetry_label(o.category) for o in objs], dtype="<U32"),
    }


def _view_ground_truth(scene, v, cam_to_world, view, observed_ids, obs_cfg) -> dict[str, np.ndarray]:
    world_to_cam = invert(cam_to_world)
    nocs_to_cam = np.stack([world_to_cam @ o.nocs_to_world for o in scene.objects])
    visible, handle_visible, fraction = [], [], []
    for o in scene.objects:
        mask = view.instance_ids == o.instance_id
        n_visible = int(np.count_nonzero(mask))
        visible.append(n_visible)
        amodal = view.amodal_pixels.get(o.instance_id, 0)
        fraction.append(min(1.0, n_visible / amodal) if amodal else 0.0)  # ties at rims
        handle_px = int(np.count_nonzero(mask & (view.part_ids == PART_HANDLE)))
        handle_visible.append(o.category == "mug" and handle_px >= obs_cfg.handle_visible_pixels)
    p = f"view_{v}/"
    return {
        p + "rotations": nocs_to_cam[:, :3, :3].astype(np.float32),
        p + "translations": nocs_to_cam[:, :3, 3].astype(np.float32),
        p + "visible_pixels": np.array(visible, dtype=np.int32),
        p + "visible_fraction": np.array(fraction, dtype=np.float32),
        p + "handle_visible": np.array(handle_visible, dtype=bool),
        p + "observed": np.array([o.instance_id in observed_ids for o in scene.objects], dtype=bool),
        p + "instance_mask_clean": view.instance_ids,
    }
