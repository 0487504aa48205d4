"""Confidence intervals of success rates (grasp success, declutter) from their counts.

A benchmark of 10 rounds gives 15-50 grasp attempts a recipe, so one attempt more or less moves a
rate by 2-7 points: a rate is reported with its interval, not alone. ``wilson_interval`` is the
Wilson score interval (``scipy.stats.binomtest(...).proportion_ci(method="wilson")``), which stays
inside [0, 1] and keeps its coverage near 0 and 1 where the normal approximation fails.

It treats the trials (attempts, objects) as independent. Attempts in one round share a scene, so
the true interval is somewhat wider; read it as a lower bound on the uncertainty.
"""

from __future__ import annotations

from scipy.stats import binomtest


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float] | None:
    """(low, high) in [0, 1]: the Wilson score interval of ``successes`` of ``trials`` at
    ``confidence``; None when there are no trials."""
    successes, trials = int(successes), int(trials)
    if trials < 0 or not 0 <= successes <= max(trials, 0):
        raise ValueError(f"wilson_interval: need 0 <= successes <= trials, got {successes} of {trials}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"wilson_interval: confidence must lie in (0, 1), got {confidence}")
    if trials == 0:
        return None
    ci = binomtest(successes, trials).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)
