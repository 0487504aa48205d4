"""``GraspEnv``: clutter removal with a parallel-jaw gripper, as a gymnasium environment.

Task (VGN's clutter-removal protocol): a scene of a recipe is dropped on the table and settled;
the agent sees one depth camera and the per-instance partial clouds, and chooses one grasp per
step. A grasped object is removed and the scene is observed again. The episode terminates when
the table is clear, and is truncated after ``max_consecutive_failures`` failed attempts in a
row, after ``max_attempts`` attempts, or when objects remain but none is observed.
Reward: 1 per successful grasp, else 0.

Observation (``gymnasium.spaces.Dict``; K = ``max_instances``, N0 = the recipe's
``points_per_instance``; camera frame OpenCV, metres): ``depth`` (H, W) float32, 0 = no return;
``instance_mask`` (H, W) int32; ``intrinsics`` (3, 3); ``camera_to_world`` (4, 4) (world z up,
table top z = 0); per slot ``valid`` (K,) int8, ``instance_ids`` (K,) int32, ``categories`` (K,)
index into ``simgen.CATEGORIES``, ``points`` and ``normals`` (K, N0, 3) float32,
``visible_pixels`` (K,) int32. Observed instances fill the first slots in increasing id; empty
slots are zeros. Nothing in it is a pose, size or mesh.

Action (``Box(-1, 1, (7,), float32)``, normalised as gymnasium recommends): a grasp in the world
frame, decoded by ``GraspActionCodec`` (``env.unwrapped.action_codec``; build actions with its
``encode``): the grasp frame's origin (the TCP) x, y over the table (``a * half table size``) and z
above it (``(a + 1) / 2 * workspace_height``), metres; its orientation as a rotation vector
(``pi * a``, radians; the grasp frame's z is the approach direction, y the closing axis, see
``simgen.envs.gripper_geometry``); the opening of the pads before closing
(``(a + 1) / 2 * max_opening``, metres). Out-of-range values are clipped to the box and
``info["action_clipped"]`` says so; a non-finite action raises ``ValueError``.

``info``: ``outcome`` (``simgen.envs.grasp_world.OUTCOMES``, or ``"reset"``), ``grasped_instance``,
``removed``, ``knocked_off``, ``collided_with`` (on a collision: the instance id the hand touched,
0 for the table), ``opening_after_close``, ``settle_steps`` (simulation steps the scene took to
come to rest after the attempt), ``frozen_objects`` (objects static during the attempt's motions,
``AttemptConfig.freeze_margin``), ``attempts``, ``successes``, ``objects_placed``, ``objects_removed``
(grasped), ``objects_remaining``, ``consecutive_failures``, ``action_clipped`` and, when the
episode is truncated, ``truncation`` (why). Ground truth goes to ``info["ground_truth"]`` only in
an environment made with ``ground_truth=True`` (evaluation): per observed slot the NOCS ->
camera rotation, translation, scale, size, the complete NOCS-frame shape points, and more.

Randomness: ``reset(seed=...)`` seeds ``self.np_random``; each episode draws one episode seed from
it, and the layout, the camera and every observation's sensor noise and point draw come from
``SeedSequence`` children of that seed, so an episode replays exactly from its reset seed.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import time
from pathlib import Path

import gymnasium
import numpy as np
import trimesh
from gymnasium import spaces
from scipy.spatial.transform import Rotation

from simgen import CATEGORIES
from simgen.assets.library import build_asset_pool, category_prior
from simgen.assets.seeds import name_key
from simgen.camera import Intrinsics, sample_camera_to_world
from simgen.collision import COLLISION_DETAILS
from simgen.config import ConfigError, load_dataclass, load_yaml_mapping
from simgen.envs.color_view import ColorRenderer
from simgen.envs.grasp_world import AttemptConfig, GraspWorld, OUTCOME_SUCCESS
from simgen.envs.gripper import GripperDynamics
from simgen.envs.gripper_geometry import GripperGeometry
from simgen.observations import extract_instances
from simgen.pipeline import SceneGenerator, symmetry_label
from simgen.recipe import REST_TESTS, AssetsConfig, Recipe, load_recipe
from simgen.sensors import apply_depth_model, apply_mask_noise
from simgen.transforms import invert, make_transform

#: The recipes shipped in the repository's scenes/ folder (the registered ids use them).
SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"

#: Bound of the camera-to-world entries (metres for the translation), so the space is finite.
CAMERA_RANGE = 10.0

#: SeedSequence stream tags under an episode seed.
LAYOUT_STREAM, OBSERVATION_STREAM = 0, 1


@dataclasses.dataclass(frozen=True)
class GraspEnvConfig:
    """Task settings of ``GraspEnv`` (YAML-loadable with ``load_grasp_env_config``; unknown keys rejected)."""

    #: Observation slots; must hold the recipe's largest object count.
    max_instances: int = 12
    #: Step limit of an episode (truncation).
    max_attempts: int = 30
    #: Failed attempts in a row that truncate the episode (VGN: 2).
    max_consecutive_failures: int = 2
    #: Seed of the asset pool the scenes draw their instances from.
    asset_seed: int = 0
    #: Height of the workspace above the table (the action box's z range), metres.
    workspace_height: float = 0.5
    #: Points of each category prior (``env.priors``).
    prior_points: int = 2048
    #: Ground-truth complete-shape points per instance (``info["ground_truth"]["dense_points"]``).
    dense_points: int = 2048
    #: (min, max) metres from the look-at point that the env's camera is drawn at; None keeps the
    #: recipe's. The recipes' 0.6-0.9 m (packed, pile) suit datasets, but at that range 36 % of the
    #: packed scenes' objects stuck out of the 640x480 image (tall bottles at its top edge), and
    #: the planners put fingers where the camera never looked; at 0.85-1.1 m 11 % do
    #: (docs/grasping.md). The elevation and azimuth stay the recipe's.
    camera_distance: tuple[float, float] | None = (0.85, 1.1)
    #: Collision detail of the simulated objects (``simgen.collision.VHACD_PRESETS``), in place of
    #: the recipe's ``physics.collision_detail``; None keeps the recipe's. The recipes' ``standard``
    #: hulls stick out of the rendered meshes by 5-9 mm (p95) on every concave category but laptops,
    #: where an estimate that is right about the mesh still meets them; ``fine`` hulls, by 1-3 mm
    #: (cans 4-5 mm either way). The first env on a machine computes the fine hulls of its assets
    #: once (3-18 s each; the 96 assets of the default pool took 7 min on two cores).
    collision_detail: str | None = "fine"
    #: How the scene generator tests "at rest" while settling a new scene (``PhysicsConfig.
    #: rest_test``), in place of the recipe's; None keeps the recipe's. With ``velocity`` (the
    #: recipes') 2 of 120 pile resets ran to the recipe's 4800-step cap (4.1 s each), since
    #: PyBullet reports speeds for resting bodies there, and were drawn again (docs/grasping.md).
    rest_test: str | None = "pose"
    attempt: AttemptConfig = AttemptConfig()
    gripper: GripperGeometry = GripperGeometry()
    dynamics: GripperDynamics = GripperDynamics()

    def __post_init__(self) -> None:
        if self.collision_detail is not None and self.collision_detail not in COLLISION_DETAILS:
            raise ConfigError(f"collision_detail: unknown detail {self.collision_detail!r}; accepted: "
                              f"{', '.join(COLLISION_DETAILS)} or null")
        if self.rest_test is not None and self.rest_test not in REST_TESTS:
            raise ConfigError(f"rest_test: unknown test {self.rest_test!r}; accepted: {', '.join(REST_TESTS)} or null")
        if self.camera_distance is not None:
            low, high = self.camera_distance
            if not 0 < low <= high:
                raise ConfigError(f"camera_distance: expected 0 < min <= max metres, got {list(self.camera_distance)}")


@functools.lru_cache(maxsize=8)
def _asset_pool(assets: AssetsConfig, categories: tuple[str, ...], seed: int):
    """The asset pool, built once per process for each (assets config, categories, seed).

    Environments of one process (a sync vector env, repeated ``make``) share it; nothing
    modifies an asset after it is built.
    """
    return build_asset_pool(assets, categories, seed=seed)


@functools.lru_cache(maxsize=32)
def _category_prior(category: str, points: int) -> np.ndarray:
    return category_prior(category, points, seed=0)


def load_grasp_env_config(path: str | Path) -> GraspEnvConfig:
    return load_dataclass(GraspEnvConfig, load_yaml_mapping(path), str(path))


def resolve_recipe(recipe: str | Path | Recipe) -> Recipe:
    """A ``Recipe``, a YAML path, or the name of a recipe in the repository's scenes/ folder."""
    if isinstance(recipe, Recipe):
        return recipe
    path = Path(recipe)
    if not path.suffix:
        path = SCENES_DIR / f"{recipe}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in SCENES_DIR.glob("*.yaml")))
        raise FileNotFoundError(f"recipe {recipe!r}: no file {path}; give a YAML path or one of: {known}")
    return load_recipe(path)


class GraspEnv(gymnasium.Env):
    """Clutter removal on a table of the recipe's scenes with a free-floating parallel-jaw hand."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, recipe: str | Path | Recipe = "tabletop", config: GraspEnvConfig | str | Path | None = None,
                 ground_truth: bool = False, render_mode: str | None = None, cache_dir: str | Path | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: accepted None or {self.metadata['render_modes']}")
        if config is None:
            config = GraspEnvConfig()
        elif not isinstance(config, GraspEnvConfig):
            config = load_grasp_env_config(config)
        self.config = config
        self.recipe = resolve_recipe(recipe)
        physics = {k: v for k, v in (("collision_detail", config.collision_detail), ("rest_test", config.rest_test))
                   if v is not None}
        if physics:
            self.recipe = dataclasses.replace(self.recipe, physics=dataclasses.replace(self.recipe.physics, **physics))
        self.render_mode = render_mode
        self.ground_truth = bool(ground_truth)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self._check_config()

        r, cam = self.recipe, self.recipe.camera
        self.gripper = config.gripper
        self.pool = _asset_pool(r.assets, tuple(r.objects.categories), config.asset_seed)
        # The scene generator owns the GL renderer: made at the first reset, so that an env built only
        # to read its spaces (AsyncVectorEnv's dummy env in the parent process) never initialises EGL,
        # whose state does not survive the fork into the workers.
        self._generator_instance: SceneGenerator | None = None
        self.intrinsics = Intrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
        self.priors = {c: _category_prior(c, config.prior_points).copy() for c in r.objects.categories}
        self._color: ColorRenderer | None = None
        self._dense_points: dict[str, np.ndarray] = {}
        self._inertials: dict = {}
        self._world: GraspWorld | None = None
        self._closed = False

        K, n0 = config.max_instances, r.observation.points_per_instance
        h, w = cam.height, cam.width
        self.max_instances = K
        self.observation_space = spaces.Dict({
            "depth": spaces.Box(0.0, cam.zfar, (h, w), np.float32),
            "instance_mask": spaces.Box(0, 255, (h, w), np.int32),
            "intrinsics": spaces.Box(0.0, 1e5, (3, 3), np.float32),
            "camera_to_world": spaces.Box(-CAMERA_RANGE, CAMERA_RANGE, (4, 4), np.float32),
            "valid": spaces.MultiBinary(K),
            "instance_ids": spaces.Box(0, 255, (K,), np.int32),
            "categories": spaces.MultiDiscrete(np.full(K, len(CATEGORIES))),
            "points": spaces.Box(-cam.zfar, cam.zfar, (K, n0, 3), np.float32),
            "normals": spaces.Box(-1.0, 1.0, (K, n0, 3), np.float32),
            "visible_pixels": spaces.Box(0, h * w, (K,), np.int32),
        })
        t = r.table
        self.action_codec = GraspActionCodec(t.size_x / 2, t.size_y / 2, config.workspace_height,
                                             config.gripper.max_opening)
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)
        self.attempt_frames: list[np.ndarray] = []
        #: Wall-clock seconds of the latest resets and steps, and of each step's parts: the attempt's
        #: motions (``attempt_motion``), the settling after it (``settle``) and the new observation
        #: (``observe``); the last 1000 of each, bounded in long runs.
        self.timings: dict[str, collections.deque] = collections.defaultdict(lambda: collections.deque(maxlen=1000))

    def _check_config(self) -> None:
        c, r = self.config, self.recipe
        if c.max_instances < r.objects.count[1]:
            raise ConfigError(f"max_instances = {c.max_instances} is below recipe {r.name!r}'s largest object count "
                              f"{r.objects.count[1]}; raise max_instances")
        if c.max_instances > 255:
            raise ConfigError("max_instances must be <= 255 (instance ids are 8-bit in the mask)")
        if c.max_attempts < 1 or c.max_consecutive_failures < 1:
            raise ConfigError("max_attempts and max_consecutive_failures must be >= 1")
        if r.camera.views != 1:
            raise ConfigError(f"recipe {r.name!r} has camera.views = {r.camera.views}; the grasping env observes "
                              "with one camera (set views: 1)")

    # -- gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        t0 = time.perf_counter()
        if self._world is not None:
            self._world.close()
            self._world = None
        self._episode_seed = int(self.np_random.integers(2**63))
        layout_rng = np.random.default_rng(np.random.SeedSequence([self._episode_seed, LAYOUT_STREAM]))
        rejections: collections.Counter = collections.Counter()
        scene = self._generator.settle_scene(0, layout_rng, rejections)
        cam = self.recipe.camera
        distance = cam.distance if self.config.camera_distance is None else self.config.camera_distance
        self.camera_to_world = sample_camera_to_world(layout_rng, distance, cam.elevation, cam.azimuth,
                                                      cam.look_at_jitter, np.zeros(3))
        self._world = GraspWorld(scene.objects, self.recipe.table, self.recipe.physics, self.config.gripper,
                                 self.config.dynamics, self.config.attempt, self.cache_dir, self._inertials)
        self._placed = len(scene.objects)
        self._placed_categories = {o.instance_id: o.category for o in scene.objects}
        self._attempts = self._successes = self._consecutive_failures = 0
        self._observation_index = 0
        knocked = self._world.knock_off_check()
        obs = self._observe()
        self.timings["reset"].append(time.perf_counter() - t0)
        info = self._info(outcome="reset", knocked_off=knocked)
        return obs, info

    def step(self, action):
        if self._world is None:
            raise RuntimeError("call reset() before step()")
        t0 = time.perf_counter()
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (7,):
            raise ValueError(f"action must have 7 values [x, y, z, rx, ry, rz, width], got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action has non-finite values: {action.tolist()}")
        clipped = np.clip(action, -1.0, 1.0)
        grasp, opening = self.action_codec.decode(clipped)
        self.attempt_frames = []
        frames = self._record_frame() if self.render_mode == "rgb_array" else None
        result = self._world.attempt(grasp, opening, frames)
        self.timings["attempt_motion"].append(result.motion_s)
        self.timings["settle"].append(result.settle_s)
        self._attempts += 1
        success = result.outcome == OUTCOME_SUCCESS
        self._successes += int(success)
        self._consecutive_failures = 0 if success else self._consecutive_failures + 1
        t_observe = time.perf_counter()
        obs = self._observe()
        self.timings["observe"].append(time.perf_counter() - t_observe)
        terminated = not self._world.objects
        truncation = None
        if not terminated:
            if self._consecutive_failures >= self.config.max_consecutive_failures:
                truncation = "consecutive_failures"
            elif self._attempts >= self.config.max_attempts:
                truncation = "max_attempts"
            elif not obs["valid"].any():
                truncation = "nothing_observed"
        self.timings["step"].append(time.perf_counter() - t0)
        info = self._info(outcome=result.outcome, grasped=result.grasped_instance, removed=result.removed,
                          knocked_off=result.knocked_off, clipped=bool(np.any(clipped != action)))
        info["opening_after_close"] = result.opening_after_close
        info["collided_with"] = result.collided_with
        info["settle_steps"] = result.settle_steps
        info["frozen_objects"] = result.frozen
        if truncation:
            info["truncation"] = truncation
        return obs, float(success), terminated, truncation is not None, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._world is None:
            raise RuntimeError("call reset() before render()")
        return self._colour().render(self._world.scene, self.camera_to_world)

    def close(self):
        if self._closed:
            return
        self._closed = True
        if self._world is not None:
            self._world.close()
            self._world = None
        if self._color is not None:
            self._color.close()
            self._color = None
        if self._generator_instance is not None:
            self._generator_instance.close()
            self._generator_instance = None

    # -- internals --------------------------------------------------------------------------
    @property
    def _generator(self) -> SceneGenerator:
        if self._closed:
            raise RuntimeError("this environment is closed")
        if self._generator_instance is None:
            self._generator_instance = SceneGenerator(self.recipe, self.pool, seed=0, cache_dir=self.cache_dir)
        return self._generator_instance

    def _colour(self) -> ColorRenderer:
        if self._color is None:
            cam = self.recipe.camera
            self._color = ColorRenderer(self._generator.renderer.offscreen, self.intrinsics, self.recipe.table,
                                        cam.znear, cam.zfar)
        return self._color

    def _record_frame(self):
        def frame():
            pose = self._world.gripper.pose()
            width = self._world.gripper.opening()
            boxes = [(pose @ make_transform(translation=c), h) for c, h in self.gripper.boxes(width)]
            self.attempt_frames.append(self._colour().render(self._world.scene, self.camera_to_world, boxes))
        return frame

    def _observe(self) -> dict[str, np.ndarray]:
        """Render the current scene, corrupt it with the recipe's sensor model, cut the clouds out."""
        r, cfg = self.recipe, self.recipe.observation
        seq = np.random.SeedSequence([self._episode_seed, OBSERVATION_STREAM, self._observation_index])
        sensor_rng, points_rng = (np.random.default_rng(s) for s in seq.spawn(2))
        self._observation_index += 1
        scene = self._world.scene
        view = self._generator.renderer.render(scene, self.camera_to_world)
        depth = apply_depth_model(view.depth, r.sensor, sensor_rng)
        depth[depth > r.camera.zfar] = 0.0  # beyond the sensor's range (noise can push the floor there): no return
        mask = apply_mask_noise(view.instance_ids, view.depth, r.sensor.mask_noise_max_pixels, sensor_rng)
        categories = {o.instance_id: o.category for o in scene.objects}
        K = self.intrinsics.matrix
        instances = extract_instances(depth, mask, K, categories, cfg.points_per_instance, cfg.min_visible_pixels,
                                      points_rng)
        self._observed = instances
        n, n0 = self.max_instances, cfg.points_per_instance
        obs = {
            "depth": depth.astype(np.float32),
            "instance_mask": mask.astype(np.int32),
            "intrinsics": K.astype(np.float32),
            "camera_to_world": self.camera_to_world.astype(np.float32),
            "valid": np.zeros(n, np.int8),
            "instance_ids": np.zeros(n, np.int32),
            "categories": np.zeros(n, np.int64),
            "points": np.zeros((n, n0, 3), np.float32),
            "normals": np.zeros((n, n0, 3), np.float32),
            "visible_pixels": np.zeros(n, np.int32),
        }
        for k, inst in enumerate(instances):
            obs["valid"][k] = 1
            obs["instance_ids"][k] = inst.instance_id
            obs["categories"][k] = CATEGORIES.index(inst.category)
            obs["points"][k] = inst.points
            obs["normals"][k] = np.clip(inst.normals, -1.0, 1.0)
            obs["visible_pixels"][k] = inst.visible_pixels
        return obs

    def _info(self, outcome: str, grasped: int = 0, removed=(), knocked_off=(), clipped: bool = False) -> dict:
        remaining = len(self._world.objects)
        info = {
            "outcome": outcome,
            "grasped_instance": int(grasped),
            "grasped_category": self._placed_categories.get(int(grasped), ""),
            "removed": [int(i) for i in removed],
            "knocked_off": [int(i) for i in knocked_off],
            "attempts": self._attempts,
            "successes": self._successes,
            "consecutive_failures": self._consecutive_failures,
            "objects_placed": self._placed,
            "objects_removed": self._successes,
            "objects_remaining": remaining,
            "placed_categories": dict(self._placed_categories),
            "action_clipped": clipped,
        }
        if self.ground_truth:
            info["ground_truth"] = self._ground_truth()
        return info

    def _dense(self, asset) -> np.ndarray:
        points = self._dense_points.get(asset.asset_id)
        if points is None:
            rng = np.random.default_rng(np.random.SeedSequence([self.config.asset_seed, name_key(asset.asset_id)]))
            dense, _ = trimesh.sample.sample_surface(asset.mesh, self.config.dense_points, seed=int(rng.integers(2**31)))
            points = self._dense_points[asset.asset_id] = np.asarray(dense, np.float32)
        return points

    def _ground_truth(self) -> dict:
        """Evaluation only: the truth of every observed slot (rows aligned with the observation's valid slots)."""
        world_to_camera = invert(self.camera_to_world)
        by_id = {o.instance_id: o for o in self._world.objects}
        rows = [by_id[i.instance_id] for i in self._observed]
        nocs_to_camera = [world_to_camera @ o.nocs_to_world for o in rows]
        return {
            "instance_ids": np.array([o.instance_id for o in rows], np.int32),
            "categories": [o.category for o in rows],
            "asset_ids": [o.asset.asset_id for o in rows],
            "rotation": np.array([T[:3, :3] for T in nocs_to_camera], np.float64).reshape(-1, 3, 3),
            "translation": np.array([T[:3, 3] for T in nocs_to_camera], np.float64).reshape(-1, 3),
            "scale": np.array([o.scale for o in rows], np.float64),
            "size": np.array([o.asset.size for o in rows], np.float64).reshape(-1, 3),
            "dense_points": np.array([self._dense(o.asset) for o in rows], np.float32).reshape(
                -1, self.config.dense_points, 3),
            "symmetry": [symmetry_label(o.category) for o in rows],
            "nocs_to_world": np.array([o.nocs_to_world for o in rows], np.float64).reshape(-1, 4, 4),
            "all_instance_ids": np.array(sorted(by_id), np.int32),
        }


@dataclasses.dataclass(frozen=True)
class GraspActionCodec:
    """World grasps <-> the environment's normalised actions in [-1, 1]^7.

    ``a = [ax, ay, az, arx, ary, arz, aw]``: TCP at ``(ax * table_half_x, ay * table_half_y,
    (az + 1) / 2 * workspace_height)`` metres (world), grasp frame -> world rotation vector
    ``pi * (arx, ary, arz)`` radians, pad opening ``(aw + 1) / 2 * max_opening`` metres. Every
    rotation has a rotation vector of norm <= pi, so every grasp over the table has an action.
    """

    table_half_x: float
    table_half_y: float
    workspace_height: float
    max_opening: float

    def decode(self, action: np.ndarray) -> tuple[np.ndarray, float]:
        """(grasp frame -> world (4, 4), opening width in metres) of a (7,) action."""
        a = np.asarray(action, dtype=np.float64).reshape(7)
        position = np.array([a[0] * self.table_half_x, a[1] * self.table_half_y,
                             (a[2] + 1.0) / 2.0 * self.workspace_height])
        rotation = Rotation.from_rotvec(np.pi * a[3:6]).as_matrix()
        return make_transform(rotation, position), float((a[6] + 1.0) / 2.0 * self.max_opening)

    def encode(self, grasp_to_world: np.ndarray, width: float) -> np.ndarray:
        """The (7,) float32 action of a grasp pose (4, 4) and an opening (m); values outside the box are not clipped."""
        T = np.asarray(grasp_to_world, dtype=np.float64)
        p = T[:3, 3]
        rotvec = Rotation.from_matrix(T[:3, :3]).as_rotvec()
        a = np.concatenate([[p[0] / self.table_half_x, p[1] / self.table_half_y,
                             2.0 * p[2] / self.workspace_height - 1.0], rotvec / np.pi,
                            [2.0 * width / self.max_opening - 1.0]])
        return a.astype(np.float32)
