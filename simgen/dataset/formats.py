"""Which layout a dataset folder is in, and its observations whatever the layout.

    native  simgen's own: ``manifest.json`` + ``observations/`` (``ObservationReader``)
    nocs    NOCS (REAL275 / CAMERA25): ``[SPLIT/]scene_<n>/<frame:04d>_depth.png`` + ``_meta.txt``
            (``simgen.dataset.import_nocs``)
    bop     BOP scenewise: ``[SPLIT/]<scene:06d>/scene_camera.json`` (``simgen.dataset.import_bop``)

Observation side only: this module reaches neither ``ground_truth_reader`` nor any ``*_truth``
module (a test reads the import graph); ``simgen.dataset.formats_truth`` opens the ground truth.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from simgen.dataset import layout

FORMATS = ("native", "nocs", "bop")
_NOCS_SCENE = re.compile(r"^(scene_\d+|\d{5})$")
_NOCS_DEPTH = re.compile(r"^\d{4}_depth\.png$")
_BOP_SCENE = re.compile(r"^\d{6}$")


def _is_native(folder: Path) -> bool:
    return (folder / layout.MANIFEST).is_file() and (folder / layout.OBSERVATIONS).is_dir()


def _is_nocs(folder: Path) -> bool:
    for d in folder.iterdir():
        if d.is_dir() and _NOCS_SCENE.match(d.name):
            if any(_NOCS_DEPTH.match(p.name) and (d / p.name.replace("_depth.png", "_meta.txt")).is_file()
                   for p in d.iterdir()):
                return True
    return False


def _is_bop(folder: Path) -> bool:
    return any(d.is_dir() and _BOP_SCENE.match(d.name) and (d / "scene_camera.json").is_file() for d in folder.iterdir())


def detect_format(root: str | Path) -> str:
    """'native', 'nocs' or 'bop' from what the folder (or a split folder up to two levels
    below it) holds.

    Raises ``FileNotFoundError`` for a missing folder and ``ValueError`` naming what was looked for
    when no layout (or more than one) matches.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such dataset folder")
    if _is_native(root):
        return "native"
    found, level = set(), [root]
    for _ in range(3):  # the folder, then up to two levels of split folders (NOCS real/test, BOP test)
        for folder in level:
            if _is_nocs(folder):
                found.add("nocs")
            if _is_bop(folder):
                found.add("bop")
        if found:
            break
        level = sorted(d for folder in level for d in folder.iterdir() if d.is_dir())
    if len(found) == 1:
        return found.pop()
    if found:
        raise ValueError(f"{root}: holds both NOCS and BOP layouts; give --format nocs or --format bop")
    raise ValueError(
        f"{root}: no known dataset layout: native needs {layout.MANIFEST} + {layout.OBSERVATIONS}/, NOCS "
        "scene_<n>/NNNN_depth.png + NNNN_meta.txt, BOP NNNNNN/scene_camera.json (in the folder or up to two "
        "levels below)")


def resolve_format(root: str | Path, fmt: str | None) -> str:
    """``fmt`` checked against :data:`FORMATS`, or the detected format when None."""
    if fmt is None:
        return detect_format(root)
    if fmt not in FORMATS:
        raise ValueError(f"unknown dataset format {fmt!r}; accepted: {', '.join(FORMATS)}")
    return fmt


def open_observations(root: str | Path, fmt: str | None = None, seed: int | None = None):
    """The observation reader of a dataset in any supported layout (``ObservationReader``'s interface:
    ``indices``, ``categories``, ``scene(i)``, ``prior(c)``, ``priors()``).

    ``seed`` selects the point draw of an import without sidecar (default 0); native datasets and
    exports with a sidecar ignore it (their seed is recorded).
    """
    fmt = resolve_format(root, fmt)
    if fmt == "native":
        from simgen.dataset.observation_reader import ObservationReader

        return ObservationReader(root)
    if fmt == "nocs":
        from simgen.dataset.import_nocs import NocsObservationReader

        return NocsObservationReader(root, seed=seed)
    from simgen.dataset.import_bop import BopObservationReader

    return BopObservationReader(root, seed=seed)


def dataset_digest(root: str | Path, reader) -> str:
    """sha256 identifying the dataset a report was computed on: of ``manifest.json`` for a native
    dataset (it holds every scene's checksums), else the importer's digest of its sidecar and
    frame files (names and sizes)."""
    digest = getattr(reader, "digest", None)
    if callable(digest):
        return digest()
    return hashlib.sha256((Path(root) / layout.MANIFEST).read_bytes()).hexdigest()
