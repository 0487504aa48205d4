"""Byte-reproducible ``.npz`` files written atomically.

``numpy.savez`` stamps each member with the current time, so identical arrays give different
bytes; here every member gets a fixed timestamp, so the same arrays always give the same file
(and checksum). Strings are stored as fixed-width unicode arrays: no pickle is ever needed.
"""

from __future__ import annotations

import io
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

_FIXED_TIME = (1980, 1, 1, 0, 0, 0)


def npz_bytes(arrays: dict[str, np.ndarray], compress: int = 1, name: str = "npz") -> bytes:
    """The bytes of the ``.npz`` holding ``arrays`` (members sorted by key, fixed timestamps).

    Keys may contain '/' to group members. ``compress`` is the zlib level (0 = stored). ``name``
    names the file in errors. The same arrays always give the same bytes, wherever they are made
    (``simgen generate --backend ray`` makes them on the workers and writes them on the driver).
    """
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=method, compresslevel=compress or None) as zf:
        for key in sorted(arrays):
            arr = np.asarray(arrays[key])
            if arr.dtype == object:
                raise TypeError(f"{name}: member {key!r} has dtype object; store strings as str arrays")
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.require(arr, requirements='C'), allow_pickle=False)  # keeps 0-d
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_FIXED_TIME)
            info.compress_type = method
            zf.writestr(info, buf.getvalue())
    return out.getvalue()


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a temporary file in the same folder, flushed to
    disk, then renamed over ``path``; nothing is left behind on failure."""
    path = Path(path)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_npz(path: Path, arrays: dict[str, np.ndarray], compress: int = 1) -> None:
    """Write ``arrays`` to ``path`` atomically (``npz_bytes``, then ``write_bytes_atomic``).

    Keys may contain '/' to group members. ``compress`` is the zlib level (0 = stored).
    """
    path = Path(path)
    write_bytes_atomic(path, npz_bytes(arrays, compress, path.name))


class CorruptFileError(ValueError):
    """An ``.npz`` that exists but cannot be read back (truncated or altered bytes)."""


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """All members of an ``.npz`` as a dict (pickle disabled).

    Raises ``CorruptFileError`` naming the file when its bytes do not decode.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, ValueError, OSError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise CorruptFileError(f"{path}: corrupt or truncated file ({type(exc).__name__}: {exc}); "
                               f"`simgen verify` on the dataset lists every damaged file") from exc
