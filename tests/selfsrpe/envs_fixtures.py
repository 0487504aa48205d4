"""Synthetic shapes, observations and a fake grasping env for the selfsrpe.envs tests.

The fake env serves the ``simgen.envs`` observation contract from a point-splatted depth image
(table + upright cylinders), so the estimator side is tested without the simulator.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from simgen import CATEGORIES
from simgen.camera import backproject
from simgen.envs.gripper_geometry import FRANKA_LIKE
from simgen.transforms import apply, invert, look_at

# -- shapes (surface samples, metres, y up, centred on the bounding box) ---------------------------


def cylinder(radius: float, height: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n', 3) surface samples of a closed cylinder about y (side and caps)."""
    side, cap = 2 * np.pi * radius * height, np.pi * radius ** 2
    ns = int(n * side / (side + 2 * cap))
    nc = (n - ns) // 2
    a, y = rng.uniform(0, 2 * np.pi, ns), rng.uniform(-height / 2, height / 2, ns)
    parts = [np.stack([radius * np.cos(a), y, radius * np.sin(a)], 1)]
    for s in (1, -1):
        r, b = radius * np.sqrt(rng.uniform(0, 1, nc)), rng.uniform(0, 2 * np.pi, nc)
        parts.append(np.stack([r * np.cos(b), np.full(nc, s * height / 2), r * np.sin(b)], 1))
    return np.concatenate(parts)


def ring_bowl(radius: float, height: float, wall: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) a bowl-like open ring about y: outer and inner walls ``wall`` apart, rim and bottom disc."""
    k = n // 4
    a = rng.uniform(0, 2 * np.pi, (4, k))
    y = rng.uniform(-height / 2, height / 2, (2, k))
    outer = np.stack([radius * np.cos(a[0]), y[0], radius * np.sin(a[0])], 1)
    inner = np.stack([(radius - wall) * np.cos(a[1]), y[1], (radius - wall) * np.sin(a[1])], 1)
    r = rng.uniform(radius - wall, radius, k)
    rim = np.stack([r * np.cos(a[2]), np.full(k, height / 2), r * np.sin(a[2])], 1)
    r = radius * np.sqrt(rng.uniform(0, 1, n - 3 * k))
    b = rng.uniform(0, 2 * np.pi, n - 3 * k)
    bottom = np.stack([r * np.cos(b), np.full(len(r), -height / 2), r * np.sin(b)], 1)
    return np.concatenate([outer, inner, rim, bottom])


def box(extents, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) surface samples of an axis-aligned box of full ``extents`` (3,), area-weighted faces."""
    e = np.asarray(extents, float)
    areas = np.array([e[1] * e[2], e[0] * e[2], e[0] * e[1]])
    face_axis = rng.choice(3, size=n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * e
    side = rng.choice([-0.5, 0.5], size=n)
    p[np.arange(n), face_axis] = side * e[face_axis]
    return p


def normalised(points: np.ndarray) -> tuple[np.ndarray, float]:
    """NOCS-like (points / diagonal, diagonal) of a metric shape centred on its box."""
    centre = (points.max(0) + points.min(0)) / 2
    diagonal = float(np.linalg.norm(points.max(0) - points.min(0)))
    return (points - centre) / diagonal, diagonal


#: NOCS (y up) -> world (z up) rotation of an upright object: NOCS y -> world z, NOCS z -> world -y.
UPRIGHT_TO_WORLD = np.stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]], axis=1)

# -- a splatted observation ------------------------------------------------------------------------


def splat(points_cam: np.ndarray, labels: np.ndarray, K: np.ndarray, height: int, width: int):
    """Z-buffer camera-frame points (N, 3) into (depth (H, W) float32, mask (H, W) int32)."""
    z = points_cam[:, 2]
    u = np.round(points_cam[:, 0] * K[0, 0] / z + K[0, 2]).astype(int)
    v = np.round(points_cam[:, 1] * K[1, 1] / z + K[1, 2]).astype(int)
    ok = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    u, v, z, labels = u[ok], v[ok], z[ok], labels[ok]
    order = np.lexsort((z, v * width + u))  # per pixel, nearest first
    pixel = (v * width + u)[order]
    first = np.r_[True, pixel[1:] != pixel[:-1]]
    depth = np.zeros(height * width, np.float32)
    mask = np.zeros(height * width, np.int32)
    depth[pixel[first]] = z[order][first]
    mask[pixel[first]] = labels[order][first]
    return depth.reshape(height, width), mask.reshape(height, width)


class FakeGraspEnv(gymnasium.Env):
    """A stand-in of ``simgen.envs.grasp_env.GraspEnv``: upright cans on a table, one camera.

    Observation, action, ``priors``, ``gripper``, ``max_instances`` and (with ``ground_truth``)
    ``info["ground_truth"]`` follow the contract; ``step`` ends the episode with outcome "empty".
    """

    metadata = {"render_modes": []}

    def __init__(self, ground_truth: bool = False, max_instances: int = 4, num_objects: int = 2,
                 points_per_instance: int = 128, height: int = 120, width: int = 160):
        self.ground_truth, self.max_instances, self.num_objects = ground_truth, max_instances, num_objects
        self.n0, self.height, self.width = points_per_instance, height, width
        self.gripper = FRANKA_LIKE
        f = width * 0.9
        self.K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], np.float32)
        self.camera_to_world = look_at(np.array([0.0, -0.45, 0.5]), np.array([0.0, 0.0, 0.03]))
        rng = np.random.default_rng(0)
        self.can_shape, self.can_scale = normalised(cylinder(0.03, 0.10, 1500, rng))
        box_prior, _ = normalised(box([0.1, 0.06, 0.08], 1024, rng))
        self.priors = {c: (self.can_shape if c == "can" else box_prior).astype(np.float32) for c in CATEGORIES}
        K, N0, H, W = max_instances, points_per_instance, height, width
        inf = np.inf
        self.observation_space = spaces.Dict({
            "depth": spaces.Box(0.0, inf, (H, W), np.float32),
            "instance_mask": spaces.Box(0, 2 ** 31 - 1, (H, W), np.int32),
            "intrinsics": spaces.Box(-inf, inf, (3, 3), np.float32),
            "camera_to_world": spaces.Box(-inf, inf, (4, 4), np.float32),
            "valid": spaces.MultiBinary(K),
            "instance_ids": spaces.Box(0, 2 ** 31 - 1, (K,), np.int32),
            "categories": spaces.MultiDiscrete([len(CATEGORIES)] * K),
            "points": spaces.Box(-inf, inf, (K, N0, 3), np.float32),
            "normals": spaces.Box(-inf, inf, (K, N0, 3), np.float32),
            "visible_pixels": spaces.Box(0, 2 ** 31 - 1, (K,), np.int32),
        })
        self.action_space = spaces.Box(np.array([-1, -1, 0, -4, -4, -4, 0], np.float32),
                                       np.array([1, 1, 1, 4, 4, 4, self.gripper.max_opening], np.float32))

    def _scene(self):
        """Object centres (n, 3) in the world, from ``self.np_random``."""
        xs = np.linspace(-0.08, 0.08, self.num_objects) + self.np_random.uniform(-0.01, 0.01, self.num_objects)
        height = self.can_scale * (self.can_shape[:, 1].max() - self.can_shape[:, 1].min())
        return np.stack([xs, self.np_random.uniform(-0.02, 0.02, self.num_objects),
                         np.full(self.num_objects, height / 2)], axis=1)

    def _observe(self):
        world_to_camera = invert(self.camera_to_world)
        g = np.linspace(-0.3, 0.3, 241)
        table = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
        parts, labels = [np.c_[table, np.zeros(len(table))]], [np.zeros(len(table), int)]
        dense = cylinder(0.03, 0.10, 30000, np.random.default_rng(1))
        dense_world = dense @ UPRIGHT_TO_WORLD.T
        for i, centre in enumerate(self.centres):
            parts.append(dense_world + centre)
            labels.append(np.full(len(dense), i + 1))
        cam = apply(world_to_camera, np.concatenate(parts))
        depth, mask = splat(cam, np.concatenate(labels), self.K, self.height, self.width)
        K, N0 = self.max_instances, self.n0
        obs = {"depth": depth, "instance_mask": mask, "intrinsics": self.K.copy(),
               "camera_to_world": self.camera_to_world.astype(np.float32),
               "valid": np.zeros(K, np.int8), "instance_ids": np.zeros(K, np.int32),
               "categories": np.zeros(K, np.int64), "points": np.zeros((K, N0, 3), np.float32),
               "normals": np.zeros((K, N0, 3), np.float32), "visible_pixels": np.zeros(K, np.int32)}
        slot = 0
        for iid in range(1, len(self.centres) + 1):
            rows, cols = np.nonzero(mask == iid)
            if len(rows) < 10:
                continue
            pts = backproject(depth, self.K, rows, cols)
            pick = (np.arange(N0) * len(pts)) // N0
            obs["valid"][slot], obs["instance_ids"][slot] = 1, iid
            obs["categories"][slot] = CATEGORIES.index("can")
            obs["points"][slot] = pts[pick]
            obs["normals"][slot] = -pts[pick] / np.linalg.norm(pts[pick], axis=1, keepdims=True)
            obs["visible_pixels"][slot] = len(rows)
            slot += 1
        return obs

    def _info(self, obs):
        info = {"outcome": "empty", "grasped_instance": 0, "removed": [], "knocked_off": []}
        if self.ground_truth:
            n = int(obs["valid"].sum())
            ids = obs["instance_ids"][:n]
            w2c = invert(self.camera_to_world)
            info["ground_truth"] = {
                "rotation": np.stack([w2c[:3, :3] @ UPRIGHT_TO_WORLD] * n) if n else np.zeros((0, 3, 3)),
                "translation": np.array([apply(w2c, self.centres[i - 1][None])[0] for i in ids]).reshape(n, 3),
                "scale": np.full(n, self.can_scale), "size": np.tile(np.ptp(self.can_shape, axis=0), (n, 1)),
                "dense_points": np.stack([self.can_shape] * n) if n else np.zeros((0, 1, 3)),
                "categories": ["can"] * n, "asset_ids": ["can_0"] * n, "instance_ids": ids.copy(),
                "symmetry": ["y"] * n,
            }
        return info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.centres = self._scene()
        obs = self._observe()
        return obs, self._info(obs)

    def step(self, action):
        obs = self._observe()
        return obs, 0.0, True, False, self._info(obs)
