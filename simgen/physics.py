"""PyBullet adapter: drop a scene's objects on the table, settle them, check the result.

A ``PhysicsWorld`` is one DIRECT-mode client with the table. ``SceneSettler`` settles every
scene in a brand-new world: Bullet's state (body and shape ids, the broadphase pair cache and
its order) would otherwise depend on which scenes the same client simulated before, and with it
the settled poses at the 1e-5 level (bullet3 issues #2746, #4613) — enough to flip a mask pixel.
Only client-independent numbers (mass, inertia) are kept across scenes.

Poses are read and written in the *mesh* frame: PyBullet reports a body's centre-of-mass
(inertial) frame, which is converted here, in one place.
"""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from simgen.assets.base import Asset
from simgen.collision import collision_mesh_path
from simgen.recipe import REST_TESTS, PhysicsConfig, TableConfig
from simgen.stdio import silenced_stdout
from simgen.scene import SceneObject
from simgen.transforms import from_pos_quat, invert, make_transform, to_pos_quat

#: Reasons a settled scene is rejected (keys of the generation summary).
REJECT_PENETRATION = "interpenetration"
REJECT_OFF_TABLE = "left_table"
REJECT_NOT_SETTLED = "not_settled"


@dataclasses.dataclass(frozen=True)
class _InertialModel:
    """Client-independent mass properties of one asset at its metric scale."""

    mass: float
    #: Inertial (centre-of-mass, principal-axes) frame in the mesh frame, metres.
    inertial_in_mesh: np.ndarray
    principal_inertia: np.ndarray


@dataclasses.dataclass
class SettleResult:
    """Outcome of one drop: settled mesh-frame poses and, if rejected, why."""

    poses: list[np.ndarray]
    steps: int
    rejection: str | None
    max_penetration: float


def inertial_model(asset: Asset, density: float) -> _InertialModel:
    """Mass (kg) and principal inertia of ``asset`` at its metric scale, solid of ``density``."""
    metric = asset.mesh.copy()
    metric.apply_scale(asset.metric_scale)
    metric.density = density
    axes = np.array(metric.principal_inertia_vectors, dtype=float).T  # columns: principal axes
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return _InertialModel(
        mass=float(metric.mass),
        inertial_in_mesh=make_transform(axes, metric.center_mass),
        principal_inertia=np.asarray(metric.principal_inertia_components, float),
    )


class SceneSettler:
    """Settles scenes one after another, each in a new ``PhysicsWorld`` (order-independent)."""

    def __init__(self, table: TableConfig, config: PhysicsConfig, cache_dir: Path | None = None):
        self.table = table
        self.config = config
        self.cache_dir = cache_dir
        self._inertials: dict[str, _InertialModel] = {}

    def settle(self, objects: list[SceneObject]) -> SettleResult:
        """``PhysicsWorld.settle`` in a fresh world: the result depends on ``objects`` alone."""
        with PhysicsWorld(self.table, self.config, self.cache_dir, self._inertials) as world:
            return world.settle(objects)


class PhysicsWorld:
    """A PyBullet DIRECT world with a table whose top is the plane z = 0.

    ``inertials`` may be shared between worlds (it holds no client state); collision shapes
    belong to this world's client.
    """

    def __init__(self, table: TableConfig, config: PhysicsConfig, cache_dir: Path | None = None,
                 inertials: dict[str, _InertialModel] | None = None):
        self.table = table
        self.config = config
        self.cache_dir = cache_dir
        with silenced_stdout():  # pybullet prints 'argv[0]=' on connect
            self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self.client.setGravity(0, 0, -9.81)
        self.client.setTimeStep(config.time_step)
        half = [table.size_x / 2, table.size_y / 2, table.thickness / 2]
        shape = self.client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        self.table_body = self.client.createMultiBody(0, shape, basePosition=[0, 0, -table.thickness / 2])
        self.client.changeDynamics(self.table_body, -1, **self._friction())
        self._inertials = {} if inertials is None else inertials
        self._shapes: dict[str, int] = {}

    def close(self) -> None:
        self.client.disconnect()

    def __enter__(self) -> "PhysicsWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _friction(self) -> dict[str, float]:
        c = self.config
        return {"lateralFriction": c.lateral_friction, "rollingFriction": c.rolling_friction,
                "spinningFriction": c.spinning_friction}

    def _inertial(self, asset: Asset) -> _InertialModel:
        model = self._inertials.get(asset.asset_id)
        if model is None:
            model = self._inertials[asset.asset_id] = inertial_model(asset, self.config.density)
        return model

    def _collision_shape(self, asset: Asset) -> int:
        shape = self._shapes.get(asset.asset_id)
        if shape is None:
            s = asset.metric_scale
            path = collision_mesh_path(asset, self.cache_dir, self.config.collision_detail)
            shape = self.client.createCollisionShape(pybullet.GEOM_MESH, fileName=str(path), meshScale=[s, s, s])
            self._shapes[asset.asset_id] = shape
        return shape

    def add_body(self, asset: Asset, nocs_to_world: np.ndarray) -> int:
        """Create a body whose mesh frame is at ``nocs_to_world``; returns the body id."""
        model = self._inertial(asset)
        pos, quat = to_pos_quat(nocs_to_world)
        ipos, iquat = to_pos_quat(model.inertial_in_mesh)
        body = self.client.createMultiBody(
            baseMass=model.mass,
            baseCollisionShapeIndex=self._collision_shape(asset),
            basePosition=pos,
            baseOrientation=quat,
            baseInertialFramePosition=ipos,
            baseInertialFrameOrientation=iquat,
        )
        self.client.changeDynamics(body, -1, localInertiaDiagonal=model.principal_inertia.tolist(), **self._friction())
        return body

    def restore_mass(self, body: int, asset: Asset) -> None:
        """Give a body made static (mass 0) its asset's mass and principal inertia again, at rest.

        Bullet recomputes the inertia from the collision shape when the mass changes, so it is set
        again as ``add_body`` sets it."""
        model = self._inertial(asset)
        self.client.changeDynamics(body, -1, mass=model.mass)
        self.client.changeDynamics(body, -1, localInertiaDiagonal=model.principal_inertia.tolist())
        self.client.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])

    def mesh_pose(self, body: int, asset: Asset) -> np.ndarray:
        """Mesh-frame (NOCS-to-world) pose of a body; PyBullet reports the inertial frame."""
        pos, quat = self.client.getBasePositionAndOrientation(body)
        world_from_inertial = from_pos_quat(pos, quat)
        return world_from_inertial @ invert(self._inertial(asset).inertial_in_mesh)

    def settle(self, objects: list[SceneObject]) -> SettleResult:
        """Drop ``objects`` from their current poses, simulate until at rest, then check.

        The objects' ``nocs_to_world`` are not modified; the settled poses are returned.
        A scene is rejected (``SettleResult.rejection``) when it did not come to rest within
        ``max_steps``, an object left the table, or two bodies interpenetrate by more than
        ``max_penetration`` metres.
        """
        cfg = self.config
        bodies = [self.add_body(o.asset, o.nocs_to_world) for o in objects]
        try:
            step, at_rest, fell = self.step_until_at_rest(bodies, cfg.max_steps)
            poses = [self.mesh_pose(b, o.asset) for b, o in zip(bodies, objects)]
            penetration = self._max_penetration(bodies)
            rejection = None
            if fell or any(self.off_table(o, p) for o, p in zip(objects, poses)):
                rejection = REJECT_OFF_TABLE
            elif not at_rest:
                rejection = REJECT_NOT_SETTLED
            elif penetration > cfg.max_penetration:
                rejection = REJECT_PENETRATION
            return SettleResult(poses, step, rejection, penetration)
        finally:
            for b in bodies:
                self.client.removeBody(b)

    def step_until_at_rest(self, bodies: list[int], max_steps: int, rest_test: str | None = None,
                           stop_on_fall: bool = True) -> tuple[int, bool, bool]:
        """Step the simulation, 4 steps at a time, until ``bodies`` are at rest or ``max_steps``.

        ``rest_test`` (default: the config's) is ``velocity`` — every body below the speed
        thresholds for ``settle_window`` consecutive steps — or ``pose`` — no body moved, over the
        last ``settle_window`` steps, more than those speeds times the window's duration
        (``moved_within``). With ``stop_on_fall`` it stops as soon as a body drops well below the
        table top (no need to wait for it to come to rest on nothing).

        Returns (steps taken, at rest, a body fell).
        """
        cfg, check_every = self.config, 4
        rest_test = cfg.rest_test if rest_test is None else rest_test
        if rest_test not in REST_TESTS:
            raise ValueError(f"rest_test: unknown test {rest_test!r}; accepted: {', '.join(REST_TESTS)}")
        calm_steps, step = 0, 0
        history = collections.deque(maxlen=max(cfg.settle_window // check_every, 1) + 1)
        if rest_test == "pose":
            history.append(self.body_poses(bodies))
        while step < max_steps:
            for _ in range(check_every):
                self.client.stepSimulation()
            step += check_every
            if stop_on_fall and self._any_fell(bodies):
                return step, False, True
            if rest_test == "pose":
                history.append(self.body_poses(bodies))
                if len(history) == history.maxlen and self.moved_within(
                        history[0], history[-1], check_every * (len(history) - 1)):
                    return step, True, False
            elif self.all_at_rest(bodies):
                calm_steps += check_every
                if calm_steps >= cfg.settle_window:
                    return step, True, False
            else:
                calm_steps = 0
        return step, False, False

    def body_poses(self, bodies: list[int]) -> list[tuple]:
        """[(position (3,), quaternion xyzw (4,))] of ``bodies``' inertial frames, world frame."""
        return [self.client.getBasePositionAndOrientation(b) for b in bodies]

    def moved_within(self, before: list[tuple], after: list[tuple], steps: int) -> bool:
        """True when, from ``before`` to ``after`` (``body_poses``), every body moved at most
        ``linear_velocity_threshold`` (m/s) and turned at most ``angular_velocity_threshold``
        (rad/s) times ``steps`` simulation steps' duration."""
        cfg = self.config
        duration = steps * cfg.time_step
        for (p0, q0), (p1, q1) in zip(before, after):
            if np.linalg.norm(np.subtract(p1, p0)) > cfg.linear_velocity_threshold * duration:
                return False
            turned = 2.0 * np.arccos(min(1.0, abs(float(np.dot(q0, q1)))))  # angle between the rotations
            if turned > cfg.angular_velocity_threshold * duration:
                return False
        return True

    def all_at_rest(self, bodies: list[int]) -> bool:
        """True when every body is below the recipe's linear and angular speed thresholds."""
        for b in bodies:
            lin, ang = self.client.getBaseVelocity(b)
            if np.linalg.norm(lin) > self.config.linear_velocity_threshold:
                return False
            if np.linalg.norm(ang) > self.config.angular_velocity_threshold:
                return False
        return True

    def _any_fell(self, bodies: list[int]) -> bool:
        """True once a body's centre of mass is well below the table top."""
        return any(self.client.getBasePositionAndOrientation(b)[0][2] < -0.1 for b in bodies)

    def _max_penetration(self, bodies: list[int]) -> float:
        """Largest penetration depth (m, >= 0) over all pairs, table included."""
        self.client.performCollisionDetection()
        worst = 0.0
        for contact in self.client.getContactPoints():
            a, b, distance = contact[1], contact[2], contact[8]
            if a != b and (a in bodies or b in bodies):
                worst = max(worst, -distance)
        return worst

    def off_table(self, obj: SceneObject, pose: np.ndarray) -> bool:
        """True when ``obj`` at mesh pose ``pose`` dips below the table top or its centre is beyond the edge."""
        obj_moved = SceneObject(obj.instance_id, obj.asset, pose)
        v = obj_moved.metric_vertices_world()
        cx, cy = v[:, :2].mean(axis=0)
        return v[:, 2].min() < -0.01 or abs(cx) > self.table.size_x / 2 or abs(cy) > self.table.size_y / 2
