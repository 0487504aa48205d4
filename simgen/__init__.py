"""simgen: cluttered tabletop depth scenes -> unlabeled per-object partial point clouds.

Ground truth is written to a separate tree and is read only by evaluation code.
See README.md for the dataset format and ../shared/DESIGN.md for the conventions.
"""

CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")

#: Categories symmetric about the NOCS y axis (the mug only when its handle is hidden).
Y_SYMMETRIC_CATEGORIES: frozenset[str] = frozenset({"bottle", "bowl", "can"})

__version__ = "0.1.0"
