"""Stable integer keys that seed random streams by name (a category, an asset file).

A stream seeded by a name does not move when other names are added, removed or reordered (a
stream seeded by a position in a list does). Python's ``hash()`` of a ``str`` is salted per
process (``PYTHONHASHSEED``), so it cannot seed anything reproducible; these keys are the first
8 bytes of the SHA-256 of the UTF-8 name, the same in every process, platform and version.
"""

from __future__ import annotations

import hashlib


def name_key(name: str) -> int:
    """A 64-bit non-negative integer for ``name``, for use in a ``numpy.random.SeedSequence``."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")
