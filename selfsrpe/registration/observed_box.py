"""The box steps that follow a pose fit, applied to one view's estimates: the levelling of upright
estimates (``level``), the lid angle of hinged categories (``lid_angle``), the table contact
(``table_contact``) and the silhouette width (``silhouette_width``). One place for ICP and the network.
"""

from __future__ import annotations

import numpy as np

from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.registration.level import level_upright
from selfsrpe.registration.lid_angle import fit_lid_angle
from selfsrpe.registration.silhouette_width import fit_silhouette_width
from selfsrpe.registration.table_contact import rest_on_table


def fit_boxes_to_view(estimates: list[InstanceEstimate], view, table_contact: bool,
                      width_categories: tuple[str, ...], lid_angle: bool = False,
                      level_upright_deg: float = 0.0) -> list[InstanceEstimate]:
    """Per estimate: first the levelling (when ``level_upright_deg`` > 0: estimates within that many
    degrees of upright), then the lid angle (when ``lid_angle``; hinged categories only), then the
    table contact (when ``table_contact``), then the silhouette width (for categories in
    ``width_categories``), from the view's ``camera_to_world`` and the instance's observed points
    (``view.points`` at the index of its ``instance_id``)."""
    if not table_contact and not width_categories and not lid_angle and level_upright_deg <= 0:
        return estimates
    c2w = np.asarray(view.camera_to_world, np.float64)
    index = {int(i): k for k, i in enumerate(view.instance_ids)}
    out = []
    for e in estimates:
        if level_upright_deg > 0:
            e = level_upright(e, c2w, level_upright_deg)
        if lid_angle:
            e = fit_lid_angle(e, view.points[index[e.instance_id]])
        if table_contact:
            e = rest_on_table(e, c2w)
        if e.category in width_categories:
            e = fit_silhouette_width(e, view.points[index[e.instance_id]], c2w)
        out.append(e)
    return out
