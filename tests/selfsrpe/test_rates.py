"""Wilson intervals of the benchmark's rates, against the closed form."""

from __future__ import annotations

import math

import pytest

from selfsrpe.evaluation.rates import wilson_interval


def closed_form(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


@pytest.mark.parametrize("k, n", [(15, 19), (47, 48), (1, 8), (24, 37), (3, 23)])
def test_wilson_interval_matches_the_closed_form_and_holds_the_rate(k, n):
    low, high = wilson_interval(k, n)
    expected = closed_form(k, n)
    assert low == pytest.approx(expected[0], abs=1e-9) and high == pytest.approx(expected[1], abs=1e-9)
    assert 0.0 <= low < k / n < high <= 1.0


def test_wilson_interval_at_the_ends_and_without_trials():
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(0, 20)[1] > 0.1
    assert wilson_interval(20, 20)[1] == pytest.approx(1.0) and wilson_interval(20, 20)[0] < 0.9
    assert wilson_interval(0, 0) is None
    narrow, wide = wilson_interval(80, 100), wilson_interval(8, 10)
    assert narrow[1] - narrow[0] < wide[1] - wide[0]


@pytest.mark.parametrize("k, n, confidence", [(5, 3, 0.95), (-1, 3, 0.95), (1, 3, 1.0), (1, 3, 0.0)])
def test_wilson_interval_rejects_impossible_counts(k, n, confidence):
    with pytest.raises(ValueError, match="wilson_interval"):
        wilson_interval(k, n, confidence)
