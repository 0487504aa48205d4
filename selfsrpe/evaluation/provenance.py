"""What a report needs to be reproduced: the estimator and its configuration, the seed, the
software and the exact dataset (the sha256 of its ``manifest.json``, which holds every scene's
checksums).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

import selfsrpe
from simgen.dataset import layout
from simgen.dataset.manifest import software_versions as simgen_software_versions, source_digest


def software_versions() -> dict[str, str]:
    """simgen's ``software_versions()`` (python, the generating packages, simgen's source digest)
    plus ``torch`` and ``selfsrpe-source`` (a digest of selfsrpe's source files)."""
    versions = dict(simgen_software_versions())
    versions["torch"] = torch.__version__
    versions["selfsrpe-source"] = source_digest(Path(selfsrpe.__file__).resolve().parent)
    return versions


def manifest_sha256(data_dir: str | Path) -> str:
    """sha256 (hex) of the bytes of the dataset's ``manifest.json``."""
    path = Path(data_dir) / layout.MANIFEST
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no dataset manifest (is {data_dir} a simgen dataset folder?)") from None


def estimator_record(estimator) -> dict:
    """The estimator's name, class, seed (None if it has none) and ``configuration()`` ({} if it
    defines none: any object with ``name`` and ``estimate`` is an estimator)."""
    configure = getattr(estimator, "configuration", None)
    seed = getattr(estimator, "seed", None)
    return {
        "name": estimator.name,
        "class": f"{type(estimator).__module__}.{type(estimator).__qualname__}",
        "seed": None if seed is None else int(seed),
        "configuration": configure() if callable(configure) else {},
    }
