"""Parameter sampling shared by the procedural families.

Each family maps a point of the unit cube (one coordinate per named draw) to its metric shape
parameters. Sampling draws the point uniformly from the ``rng`` given; the family's mean
parameters are the image of the cube's centre. Dependent parameters (a lens that must fit on
its body, a handle that must fit below the rim) are drawn as fractions of the range that is
feasible given the parameters already fixed, so every draw is buildable.
"""

from __future__ import annotations

import numpy as np


def lerp(lo: float, hi: float, t: float) -> float:
    """``lo + t (hi - lo)`` as a float; ``t`` in [0, 1] gives a value in [lo, hi]."""
    return float(lo + (hi - lo) * t)


class UnitCubeFamily:
    """Base for families whose parameters are a function of a point in the unit cube.

    Subclasses set ``category`` and ``unit_names`` and implement ``params_from_unit``.
    """

    category: str
    unit_names: tuple[str, ...]

    def params_from_unit(self, unit: dict[str, float]) -> dict[str, float]:
        """Metric shape parameters for one point of the unit cube (keys ``unit_names``)."""
        raise NotImplementedError

    def sample_params(self, rng: np.random.Generator) -> dict[str, float]:
        """Draw one instance's shape parameters (metres, radians) using only ``rng``."""
        draws = rng.random(len(self.unit_names)).tolist()
        return self.params_from_unit(dict(zip(self.unit_names, draws)))

    def mean_params(self) -> dict[str, float]:
        """The parameters at the centre of the unit cube."""
        return self.params_from_unit(dict.fromkeys(self.unit_names, 0.5))
