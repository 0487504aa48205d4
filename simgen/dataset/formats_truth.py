"""The ground truth of a dataset whatever its layout: evaluation only (``GroundTruthReader``'s
interface: ``view(i, v)``, ``asset(id)``). Trainers never import this (a test reads the import graph).
"""

from __future__ import annotations

from pathlib import Path

from simgen.dataset.formats import resolve_format


def open_ground_truth(root: str | Path, fmt: str | None = None, observations=None, seed: int | None = None):
    """The ground-truth reader of a dataset: ``ground_truth/`` (native), the ``gts/`` pickles and
    ``obj_models/`` (NOCS) or ``scene_gt.json`` and ``models/`` (BOP).

    ``observations``: the dataset's observation reader (``formats.open_observations``), so that
    both sides share one frame mapping; made here when not given.
    """
    fmt = resolve_format(root, fmt)
    if fmt == "native":
        from simgen.dataset.ground_truth_reader import GroundTruthReader

        return GroundTruthReader(root)
    if fmt == "nocs":
        from simgen.dataset.import_nocs_truth import NocsGroundTruthReader

        return NocsGroundTruthReader(root, observations=observations, seed=seed)
    from simgen.dataset.import_bop_truth import BopGroundTruthReader

    return BopGroundTruthReader(root, observations=observations, seed=seed)
