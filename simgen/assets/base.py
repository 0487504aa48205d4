"""The asset data model shared by procedural families and user meshes.

Every asset is expressed in the NOCS canonical frame of its category (DESIGN.md): y up, origin
at the centre of the tight axis-aligned bounding box, uniformly scaled so that the bounding-box
diagonal is 1. The metric object is ``metric_scale * mesh``: ``metric_scale`` is the instance's
bounding-box diagonal in metres (the ``s`` of the pose formula ``p = s R p_nocs + t``).
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np
import trimesh

#: Part labels carried per face; the mug handle is what handle visibility is measured on.
PART_BODY = 0
PART_HANDLE = 1


class AssetError(ValueError):
    """A mesh that cannot be used: names the source and the reason."""


@dataclasses.dataclass(frozen=True)
class Asset:
    """One object instance model, ready for physics and rendering.

    Attributes:
        category: one of ``simgen.CATEGORIES``.
        asset_id: stable identifier, unique within a dataset (e.g. ``mug-0007`` or a file stem).
        mesh: watertight triangle mesh in the NOCS frame (unit bounding-box diagonal, centred).
        part_labels: (F,) int8, one label per face of ``mesh`` (PART_BODY or PART_HANDLE).
        metric_scale: bounding-box diagonal of the real object, metres.
        params: shape parameters that produced the mesh (metric units), empty for user meshes.
        source: where it came from (family name or file path), for error messages and ground truth.
        corner_colours: (F, 3, 3) uint8 sRGB colour at each corner of each face of ``mesh``: a user
            mesh's own face or vertex colours, or its texture sampled at the corners' UVs; None
            when the mesh has no colours of its own (procedural shapes).
    """

    category: str
    asset_id: str
    mesh: trimesh.Trimesh
    part_labels: np.ndarray
    metric_scale: float
    params: dict[str, float]
    source: str
    corner_colours: np.ndarray | None = None

    @property
    def size(self) -> np.ndarray:
        """(3,) float32 extents of the NOCS-normalised mesh (norm 1)."""
        return np.asarray(self.mesh.extents, dtype=np.float32)


class ShapeFamily(Protocol):
    """A parametric procedural family for one category.

    ``build`` returns a *metric* mesh (metres) with y up; ``simgen.assets.nocs.to_nocs`` then
    centres and scales it. Families must produce watertight meshes for every parameter draw.
    """

    category: str

    def sample_params(self, rng: np.random.Generator) -> dict[str, float]:
        """Draw one instance's shape parameters (metric units, radians)."""
        ...

    def mean_params(self) -> dict[str, float]:
        """The family's central parameters, from which the category shape prior is built."""
        ...

    def build(self, params: dict[str, float]) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Metric mesh (y up, front per the category convention) and (F,) int8 part labels."""
        ...
