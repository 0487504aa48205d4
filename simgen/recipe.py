"""Scene recipes: the typed, validated content of ``scenes/*.yaml``.

A recipe says what goes on the table (how many objects of which categories, from which asset
source), how they are placed (scatter, packed, pile), how physics settles them, where the
cameras are, which sensor model corrupts depth, and how observations are cut out. Angles are
given in degrees in YAML (``*_deg`` keys) and converted to radians here; everything else is SI.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Optional

from simgen import CATEGORIES
from simgen.camera import REAL275_CX, REAL275_CY, REAL275_FX, REAL275_FY
from simgen.collision import COLLISION_DETAILS
from simgen.config import ConfigError, check_range, load_dataclass, load_yaml_mapping

PLACEMENT_MODES = ("scatter", "packed", "pile")
#: Tests of "at rest" while settling (``PhysicsConfig.rest_test``).
REST_TESTS = ("velocity", "pose")
DEPTH_MODELS = ("clean", "kinect")


@dataclasses.dataclass(frozen=True)
class ObjectsConfig:
    """How many objects of which categories each scene holds."""

    count: tuple[int, int] = (3, 8)
    categories: tuple[str, ...] = CATEGORIES
    #: Relative draw weights per category (missing categories weigh 1).
    category_weights: Optional[dict[str, float]] = None


USER_MESH_SIZE_MODES = ("range", "file")
#: Units a user mesh file may be declared in (``assets.user_mesh_size.unit``), in metres.
USER_MESH_UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
USER_MUG_HANDLE_MODES = ("auto", "declared")

#: Default bounding-box diagonal range (metres) of user meshes per category: the span of the
#: procedural family's diagonals (min-max of 150 draws each, rounded out to 5 mm), so that
#: user-mesh and procedural datasets share one range of real sizes.
DEFAULT_USER_MESH_DIAGONAL_RANGE: dict[str, tuple[float, float]] = {
    "bottle": (0.17, 0.34),
    "bowl": (0.17, 0.32),
    "camera": (0.155, 0.235),
    "can": (0.11, 0.20),
    "laptop": (0.38, 0.63),
    "mug": (0.145, 0.205),
}


@dataclasses.dataclass(frozen=True)
class UserMeshSizeConfig:
    """The real size (bounding-box diagonal, metres) of each user mesh: ``assets.user_mesh_size``.

    ``mode: range`` (default): each instance's diagonal is drawn uniformly from
    ``diagonal_range[category]``, whatever the file's units; every instance has its own draw,
    from ``SeedSequence`` of (dataset seed, category name, file name), so it does not depend on
    which other files or categories there are. ``mode: file``: the file's own size, its
    coordinates read in ``unit`` (required: ``m``, ``cm`` or ``mm``), times a per-instance factor
    drawn uniformly from ``[1 - jitter, 1 + jitter]`` (same seeding); a file whose size is
    implausible in that unit (diagonal outside 1 cm - 3 m) is an error naming it.
    """

    mode: str = "range"
    #: Per category ``[min, max]`` diagonal in metres (mode range); categories left out keep
    #: ``DEFAULT_USER_MESH_DIAGONAL_RANGE``.
    diagonal_range: dict[str, tuple[float, float]] = dataclasses.field(
        default_factory=lambda: dict(DEFAULT_USER_MESH_DIAGONAL_RANGE))
    #: Unit of the files' coordinates (mode file only): m, cm or mm.
    unit: Optional[str] = None
    #: Relative half-width of the per-instance size factor (mode file only), in [0, 0.5].
    jitter: float = 0.0

    def __post_init__(self):
        # A recipe may give a few categories; the others keep their defaults (the stored recipe,
        # e.g. in a manifest, then holds every range).
        object.__setattr__(self, "diagonal_range", {**DEFAULT_USER_MESH_DIAGONAL_RANGE, **self.diagonal_range})

    def __hash__(self) -> int:  # the dict field would make the recipe unhashable
        return hash((self.mode, tuple(sorted(self.diagonal_range.items())), self.unit, self.jitter))


@dataclasses.dataclass(frozen=True)
class AssetsConfig:
    """Where instance meshes come from.

    ``source: procedural`` draws ``instances_per_category`` shapes per category from the parametric
    families once per dataset (each instance seeded by the dataset seed, its category's name and
    its index); ``source: folder`` loads ``<user_mesh_root>/<category>/*.obj|ply|glb|stl``, sized
    by ``user_mesh_size``, with mug handles labelled per ``user_mug_handle``.
    """

    source: str = "procedural"
    instances_per_category: int = 16
    user_mesh_root: Optional[str] = None
    #: Skip (with a warning, counted) user meshes that fail validation instead of stopping.
    lenient: bool = False
    #: Real size of user meshes (see UserMeshSizeConfig); default: a per-instance draw from a
    #: per-category range, so that scale is not a constant of the category.
    user_mesh_size: UserMeshSizeConfig = UserMeshSizeConfig()
    #: Handle faces of user mugs (what handle visibility is measured on). ``auto``: the part the
    #: file names ``handle`` (an OBJ object or group, a glTF node or mesh; case-insensitive) if it
    #: has one, else found from the geometry (``simgen.assets.handles``). ``declared``: every
    #: user mug must name its handle part; one that does not is an error naming the file.
    user_mug_handle: str = "auto"


@dataclasses.dataclass(frozen=True)
class TableConfig:
    """A box table whose top surface is the world plane z = 0."""

    size_x: float = 1.2
    size_y: float = 0.9
    thickness: float = 0.05
    #: The floor below the table (rendered only, so the camera sees a room, not the void).
    floor_depth: float = 0.75


@dataclasses.dataclass(frozen=True)
class PlacementConfig:
    """How objects are put on the table before physics.

    scatter: upright (``upright``) or random orientation, random yaw, non-overlapping in ``region``,
    dropped from ``drop_height``. packed: upright, random yaw, tightly side by side. pile: random
    orientations, stacked in a column over a small region and dropped from height.
    """

    mode: str = "scatter"
    #: Half extents (x, y) in metres of the area object centres are drawn from.
    region_half_extents: tuple[float, float] = (0.3, 0.22)
    drop_height: tuple[float, float] = (0.005, 0.03)
    upright: bool = True
    #: Gap in metres between the bounding circles of neighbours at placement.
    min_gap: float = 0.01


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """PyBullet settling and the acceptance checks of a settled scene."""

    time_step: float = 1.0 / 240.0
    max_steps: int = 2400
    #: All bodies must stay below these speeds for ``settle_window`` consecutive steps.
    linear_velocity_threshold: float = 0.005
    angular_velocity_threshold: float = 0.05
    settle_window: int = 24
    max_penetration: float = 0.001
    max_attempts: int = 20
    #: Kilograms per cubic metre of the closed mesh volume (light: most of these objects are hollow).
    density: float = 300.0
    lateral_friction: float = 0.7
    #: Resistance to rolling and spinning (PyBullet units, metres): cans and bottles stop rolling.
    rolling_friction: float = 0.002
    spinning_friction: float = 0.002
    #: How closely the collision hulls follow the meshes: a key of ``simgen.collision.VHACD_PRESETS``
    #: (``standard`` or ``fine``).
    collision_detail: str = "standard"
    #: How "at rest" is tested while settling: ``velocity`` reads PyBullet's base velocities
    #: against the thresholds above; ``pose`` asks that no body moved, over the last
    #: ``settle_window`` steps, more than those speeds times the window's duration. In piles
    #: PyBullet keeps reporting up to 5 mm/s for bodies whose poses no longer change, so
    #: ``velocity`` runs such scenes to ``max_steps`` and rejects them (``docs/grasping.md``).
    #: The datasets keep ``velocity``; the grasping env settles with ``pose``.
    rest_test: str = "velocity"


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Intrinsics and the ranges camera poses are drawn from (one draw per view)."""

    width: int = 640
    height: int = 480
    fx: float = REAL275_FX
    fy: float = REAL275_FY
    cx: float = REAL275_CX
    cy: float = REAL275_CY
    views: int = 1
    distance: tuple[float, float] = (0.6, 1.0)
    elevation_deg: tuple[float, float] = (30.0, 70.0)
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    look_at_jitter: float = 0.05
    znear: float = 0.05
    zfar: float = 5.0

    @property
    def elevation(self) -> tuple[float, float]:
        return (math.radians(self.elevation_deg[0]), math.radians(self.elevation_deg[1]))

    @property
    def azimuth(self) -> tuple[float, float]:
        return (math.radians(self.azimuth_deg[0]), math.radians(self.azimuth_deg[1]))


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """Depth and mask corruption (see simgen.sensors for the models)."""

    depth_model: str = "clean"
    #: kinect model: shape k of the multiplicative gamma noise (mean 1, variance 1/k).
    gamma_shape: float = 1000.0
    #: kinect model: std (m) and correlation length (pixels) of the correlated Gaussian field.
    correlated_noise_std: float = 0.002
    correlated_noise_cells: int = 16
    #: kinect model: pixels next to a depth jump above this (m) lose their return with ``edge_dropout``.
    discontinuity_threshold: float = 0.02
    edge_dropout: float = 0.8
    random_dropout: float = 0.005
    #: Mask noise imitating a detector: per-instance erosion/dilation by up to this many pixels.
    mask_noise_max_pixels: int = 0


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    """What is cut out per visible instance, and what ground truth keeps."""

    points_per_instance: int = 1024
    min_visible_pixels: int = 150
    #: Points of the complete canonical shape written to ground truth for Chamfer evaluation.
    gt_dense_points: int = 4096
    #: A mug's handle counts as visible in a view when at least this many of its pixels are.
    handle_visible_pixels: int = 20
    prior_points: int = 2048


TEXTURE_KINDS = ("none", "stripes", "checker", "noise")


@dataclasses.dataclass(frozen=True)
class HSVRange:
    """A range of colours: hue, saturation and value each drawn uniformly from ``[min, max]``.

    Hue is a fraction of the colour wheel (0 red, 1/3 green, 2/3 blue); it may run up to 2 to wrap
    (``[0.9, 1.1]``: reds). Saturation and value are in [0, 1]; colours are sRGB.
    """

    hue: tuple[float, float] = (0.0, 1.0)
    saturation: tuple[float, float] = (0.25, 0.9)
    value: tuple[float, float] = (0.25, 0.95)


@dataclasses.dataclass(frozen=True)
class LightsConfig:
    """Directional lights (no shadows), drawn per scene: how many, from where, how strong."""

    count: tuple[int, int] = (1, 3)
    #: Elevation of the direction toward each light above the table plane, and its azimuth.
    elevation_deg: tuple[float, float] = (25.0, 85.0)
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    #: Irradiance of each light on a surface facing it (1 shows the full albedo).
    intensity: tuple[float, float] = (0.3, 0.7)
    #: Irradiance every surface receives.
    ambient: tuple[float, float] = (0.15, 0.35)


@dataclasses.dataclass(frozen=True)
class AppearanceConfig:
    """Colour: the RGB image and per-point colours (``view_{v}/rgb``, ``view_{v}/point_rgb``).

    Off by default. When on, each scene draws its lights, table, floor and backdrop colours and one
    material per object from a generator of its own (see ``simgen.appearance``), so depth, points
    and ground truth are the same with colour on or off.
    """

    enabled: bool = False
    #: Object base colours (and texture second colours), for every category not in ``categories``.
    objects: HSVRange = HSVRange()
    #: Per-category colour ranges that replace ``objects`` for that category.
    categories: dict[str, HSVRange] = dataclasses.field(default_factory=dict)
    #: Relative draw weights of the procedural textures (none, stripes, checker, noise).
    textures: dict[str, float] = dataclasses.field(default_factory=lambda: {"none": 1.0})
    #: Texture periods per NOCS unit (the object's bounding-box diagonal).
    texture_scale: tuple[float, float] = (3.0, 10.0)
    #: A user mesh that carries its own colours (face, vertex or texture) shows them.
    use_mesh_colours: bool = True
    table: HSVRange = HSVRange(hue=(0.05, 0.12), saturation=(0.15, 0.5), value=(0.35, 0.8))
    floor: HSVRange = HSVRange(hue=(0.0, 1.0), saturation=(0.0, 0.2), value=(0.15, 0.45))
    #: Colour of pixels with no return (beyond the far plane), unlit.
    backdrop: HSVRange = HSVRange(hue=(0.0, 1.0), saturation=(0.0, 0.1), value=(0.6, 0.9))
    lights: LightsConfig = LightsConfig()

    def __hash__(self) -> int:  # the dict fields would make the recipe unhashable
        return hash((self.enabled, self.objects, tuple(sorted(self.categories.items())),
                     tuple(sorted(self.textures.items())), self.texture_scale, self.use_mesh_colours,
                     self.table, self.floor, self.backdrop, self.lights))


@dataclasses.dataclass(frozen=True)
class Recipe:
    name: str = "tabletop"
    description: str = ""
    objects: ObjectsConfig = ObjectsConfig()
    assets: AssetsConfig = AssetsConfig()
    table: TableConfig = TableConfig()
    placement: PlacementConfig = PlacementConfig()
    physics: PhysicsConfig = PhysicsConfig()
    camera: CameraConfig = CameraConfig()
    sensor: SensorConfig = SensorConfig()
    observation: ObservationConfig = ObservationConfig()
    appearance: AppearanceConfig = AppearanceConfig()


def validate_recipe(recipe: Recipe, where: str) -> Recipe:
    """Check values that types alone cannot; raise ConfigError naming the key."""
    o = recipe.objects
    check_range(f"{where}: objects.count", o.count, lo=1, hi=64)
    if not o.categories:
        raise ConfigError(f"{where}: objects.categories is empty")
    for c in o.categories:
        if c not in CATEGORIES:
            raise ConfigError(f"{where}: objects.categories: unknown category {c!r}; known: {', '.join(CATEGORIES)}")
    for c, w in (o.category_weights or {}).items():
        if c not in o.categories:
            raise ConfigError(f"{where}: objects.category_weights: {c!r} is not in objects.categories")
        if w < 0:
            raise ConfigError(f"{where}: objects.category_weights.{c}: weight must be >= 0, got {w}")
    a = recipe.assets
    if a.source not in ("procedural", "folder"):
        raise ConfigError(f"{where}: assets.source: unknown source {a.source!r}; accepted: procedural, folder")
    if a.source == "folder" and not a.user_mesh_root:
        raise ConfigError(f"{where}: assets.user_mesh_root is required when assets.source is 'folder'")
    if a.instances_per_category < 1:
        raise ConfigError(f"{where}: assets.instances_per_category must be >= 1, got {a.instances_per_category}")
    check_user_mesh_size(a.user_mesh_size, f"{where}: assets.user_mesh_size")
    if a.user_mug_handle not in USER_MUG_HANDLE_MODES:
        raise ConfigError(f"{where}: assets.user_mug_handle: unknown mode {a.user_mug_handle!r}; "
                          f"accepted: {', '.join(USER_MUG_HANDLE_MODES)}")
    if recipe.physics.collision_detail not in COLLISION_DETAILS:
        raise ConfigError(f"{where}: physics.collision_detail: unknown detail {recipe.physics.collision_detail!r}; "
                          f"accepted: {', '.join(COLLISION_DETAILS)}")
    if recipe.physics.rest_test not in REST_TESTS:
        raise ConfigError(f"{where}: physics.rest_test: unknown test {recipe.physics.rest_test!r}; "
                          f"accepted: {', '.join(REST_TESTS)}")
    p = recipe.placement
    if p.mode not in PLACEMENT_MODES:
        raise ConfigError(f"{where}: placement.mode: unknown mode {p.mode!r}; accepted: {', '.join(PLACEMENT_MODES)}")
    check_range(f"{where}: placement.drop_height", p.drop_height, lo=0.0, hi=2.0)
    t = recipe.table
    for key, lim in (("region_half_extents[0]", t.size_x / 2), ("region_half_extents[1]", t.size_y / 2)):
        idx = int(key[-2])
        if not 0 < p.region_half_extents[idx] <= lim:
            raise ConfigError(f"{where}: placement.{key} = {p.region_half_extents[idx]} must be in (0, {lim}] (half the table)")
    ph = recipe.physics
    if ph.time_step <= 0 or ph.max_steps < 1 or ph.max_attempts < 1 or ph.settle_window < 1:
        raise ConfigError(f"{where}: physics: time_step, max_steps, max_attempts, settle_window must be positive")
    c = recipe.camera
    check_range(f"{where}: camera.distance", c.distance, lo=0.1, hi=10.0)
    check_range(f"{where}: camera.elevation_deg", c.elevation_deg, lo=1.0, hi=90.0)
    check_range(f"{where}: camera.azimuth_deg", c.azimuth_deg, lo=-360.0, hi=720.0)
    if c.views < 1 or c.width < 8 or c.height < 8:
        raise ConfigError(f"{where}: camera: views >= 1 and width, height >= 8 required")
    s = recipe.sensor
    if s.depth_model not in DEPTH_MODELS:
        raise ConfigError(f"{where}: sensor.depth_model: unknown model {s.depth_model!r}; accepted: {', '.join(DEPTH_MODELS)}")
    for key in ("edge_dropout", "random_dropout"):
        if not 0.0 <= getattr(s, key) <= 1.0:
            raise ConfigError(f"{where}: sensor.{key} must be a probability in [0, 1], got {getattr(s, key)}")
    if s.gamma_shape <= 0 or s.correlated_noise_cells < 1 or s.mask_noise_max_pixels < 0:
        raise ConfigError(f"{where}: sensor: gamma_shape > 0, correlated_noise_cells >= 1, mask_noise_max_pixels >= 0 required")
    ob = recipe.observation
    if ob.points_per_instance < 1 or ob.min_visible_pixels < 1 or ob.gt_dense_points < 1 or ob.prior_points < 1:
        raise ConfigError(f"{where}: observation: point counts and min_visible_pixels must be >= 1")
    check_appearance(recipe.appearance, f"{where}: appearance")
    return recipe


def _check_hsv(r: HSVRange, where: str) -> None:
    check_range(f"{where}.hue", r.hue, lo=0.0, hi=2.0)
    check_range(f"{where}.saturation", r.saturation, lo=0.0, hi=1.0)
    check_range(f"{where}.value", r.value, lo=0.0, hi=1.0)


def check_appearance(a: AppearanceConfig, where: str) -> None:
    """Raise ConfigError naming ``where`` and the key when the colour section is inconsistent."""
    for key in ("objects", "table", "floor", "backdrop"):
        _check_hsv(getattr(a, key), f"{where}.{key}")
    for category, r in a.categories.items():
        if category not in CATEGORIES:
            raise ConfigError(f"{where}.categories: unknown category {category!r}; known: {', '.join(CATEGORIES)}")
        _check_hsv(r, f"{where}.categories.{category}")
    if not a.textures:
        raise ConfigError(f"{where}.textures is empty; give weights, e.g. {{none: 1.0}}")
    for name, w in a.textures.items():
        if name not in TEXTURE_KINDS:
            raise ConfigError(f"{where}.textures: unknown texture {name!r}; accepted: {', '.join(TEXTURE_KINDS)}")
        if not (w >= 0 and math.isfinite(w)):
            raise ConfigError(f"{where}.textures.{name}: weight must be a finite number >= 0, got {w}")
    if sum(a.textures.values()) <= 0:
        raise ConfigError(f"{where}.textures: the weights are all zero")
    check_range(f"{where}.texture_scale", a.texture_scale, lo=1e-3, hi=1e3)
    lights = a.lights
    check_range(f"{where}.lights.count", lights.count, lo=0, hi=8)
    check_range(f"{where}.lights.elevation_deg", lights.elevation_deg, lo=0.0, hi=90.0)
    check_range(f"{where}.lights.azimuth_deg", lights.azimuth_deg, lo=-360.0, hi=720.0)
    check_range(f"{where}.lights.intensity", lights.intensity, lo=0.0, hi=10.0)
    check_range(f"{where}.lights.ambient", lights.ambient, lo=0.0, hi=10.0)


def check_user_mesh_size(size: UserMeshSizeConfig, where: str) -> None:
    """Raise ConfigError naming ``where`` and the key when ``size`` is inconsistent."""
    if size.mode not in USER_MESH_SIZE_MODES:
        raise ConfigError(f"{where}.mode: unknown mode {size.mode!r}; accepted: {', '.join(USER_MESH_SIZE_MODES)}")
    for category, diagonal in size.diagonal_range.items():
        if category not in CATEGORIES:
            raise ConfigError(f"{where}.diagonal_range: unknown category {category!r}; known: {', '.join(CATEGORIES)}")
        check_range(f"{where}.diagonal_range.{category}", diagonal, lo=0.01, hi=3.0)
    if size.mode == "file":
        if size.unit not in USER_MESH_UNITS:
            given = "missing" if size.unit is None else f"unknown unit {size.unit!r}"
            raise ConfigError(f"{where}.unit: {given}; mode 'file' needs the unit of the files' coordinates, "
                              f"one of {', '.join(USER_MESH_UNITS)}")
        if not 0.0 <= size.jitter <= 0.5:
            raise ConfigError(f"{where}.jitter = {size.jitter}: must be in [0, 0.5] (a relative half-width)")
    else:
        # Keys that mode range would silently ignore are mistakes worth naming.
        if size.unit is not None:
            raise ConfigError(f"{where}.unit applies to mode 'file' only (mode is {size.mode!r}); "
                              f"remove it or set mode: file")
        if size.jitter != 0.0:
            raise ConfigError(f"{where}.jitter applies to mode 'file' only (mode range already draws each "
                              f"instance's size from diagonal_range)")


def recipe_from_mapping(mapping: dict, where: str = "<recipe>") -> Recipe:
    """Typed, validated recipe from a plain mapping (as loaded from YAML or a manifest)."""
    return validate_recipe(load_dataclass(Recipe, mapping, where), where)


def load_recipe(path: str | Path) -> Recipe:
    """Load and validate ``scenes/<name>.yaml``; errors name the file and the key."""
    return recipe_from_mapping(load_yaml_mapping(path), str(path))
