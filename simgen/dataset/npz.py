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


def write_npz(path: Path, arrays: dict[str, np.ndarray], compress: int = 1) -> None:
    """Write ``arrays`` to ``path`` atomically (temporary file in the same folder, then rename).

    Keys may contain '/' to group members. ``compress`` is the zlib level (0 = stored).
    """
    path = Path(path)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    try:
        with zipfile.ZipFile(tmp, "w", compression=method, compresslevel=compress or None) as zf:
            for key in sorted(arrays):
                arr = np.asarray(arrays[key])
                if arr.dtype == object:
                    raise TypeError(f"{path.name}: member {key!r} has dtype object; store strings as str arrays")
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.require(arr, requirements='C'), allow_pickle=False)  # keeps 0-d
                info = zipfile.ZipInfo(f"{key}.npy", date_time=_FIXED_TIME)
                info.compress_type = method
                zf.writestr(info, buf.getvalue())
            zf.fp.flush()
            os.fsync(zf.fp.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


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
