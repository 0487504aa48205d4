"""Facts defined once (issue 8, item 9): selfsrpe reads the y-symmetric categories and the six
NOCS categories from simgen, and spells neither list out itself."""

from __future__ import annotations

import re
from pathlib import Path

import simgen
from selfsrpe.estimators.icp import IcpConfig
from selfsrpe.evaluation import average_precision

SELFSRPE = Path(__file__).resolve().parents[2] / "selfsrpe"


def test_the_y_symmetric_categories_come_from_simgen():
    assert set(IcpConfig().symmetric_categories) == simgen.Y_SYMMETRIC_CATEGORIES
    assert tuple(average_precision.NOCS_CATEGORIES) == simgen.CATEGORIES
    # No selfsrpe module lists the y-symmetric categories as code (prose in docstrings is fine).
    spelled = re.compile(r"""["']bottle["'],\s*["']bowl["'],\s*["']can["']""")
    offenders = [str(p.relative_to(SELFSRPE)) for p in SELFSRPE.rglob("*.py") if spelled.search(p.read_text())]
    assert offenders == [], f"y-symmetric categories listed again in {offenders}; use simgen.Y_SYMMETRIC_CATEGORIES"
