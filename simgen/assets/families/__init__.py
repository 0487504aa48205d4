"""Procedural shape families, one per category, and the assets they make.

Each family (``FAMILIES[category]``) implements ``simgen.assets.base.ShapeFamily``: it samples
metric shape parameters from a numpy Generator and builds a watertight metric mesh (metres) in
the category's canonical orientation (y up; fronts per category, documented in each module).
``make_procedural_asset`` validates that mesh and normalises it into the NOCS frame.
"""

from __future__ import annotations

import numpy as np

from simgen.assets.base import Asset, ShapeFamily
from simgen.assets.families.bottle import BottleFamily
from simgen.assets.families.bowl import BowlFamily
from simgen.assets.families.camera import CameraFamily
from simgen.assets.families.can import CanFamily
from simgen.assets.families.laptop import LaptopFamily
from simgen.assets.families.mug import MugFamily
from simgen.assets.nocs import to_nocs, validate_mesh

FAMILIES: dict[str, ShapeFamily] = {
    family.category: family
    for family in (BottleFamily(), BowlFamily(), CameraFamily(), CanFamily(), LaptopFamily(), MugFamily())
}


def family_for(category: str) -> ShapeFamily:
    """The procedural family of ``category``; ValueError naming it and the valid ones otherwise."""
    try:
        return FAMILIES[category]
    except KeyError:
        raise ValueError(f"unknown category {category!r}; expected one of {sorted(FAMILIES)}") from None


def make_procedural_asset(category: str, params: dict[str, float], asset_id: str) -> Asset:
    """Build, validate and NOCS-normalise one procedural instance.

    Args:
        category: one of ``simgen.CATEGORIES``.
        params: the family's shape parameters (metres, radians), e.g. from ``sample_params``.
        asset_id: identifier stored in the asset.

    Returns:
        The Asset: mesh in the NOCS frame (centred, unit bounding-box diagonal), per-face part
        labels, ``metric_scale`` = the built mesh's bounding-box diagonal in metres, the params,
        and ``source = "procedural:<category>"``.

    Raises:
        ValueError: unknown category. AssetError: the built mesh is not a valid closed solid.
    """
    family = family_for(category)
    source = f"procedural:{category}"
    mesh, part_labels = family.build(params)
    validate_mesh(mesh, f"{source} ({asset_id})", require_watertight=True)
    nocs_mesh, metric_scale = to_nocs(mesh)
    return Asset(category=category, asset_id=asset_id, mesh=nocs_mesh, part_labels=part_labels,
                 metric_scale=metric_scale, params=dict(params), source=source)


def sample_procedural_asset(category: str, rng: np.random.Generator, asset_id: str) -> Asset:
    """Draw a family's parameters with ``rng`` and make the asset (see make_procedural_asset)."""
    return make_procedural_asset(category, family_for(category).sample_params(rng), asset_id)
