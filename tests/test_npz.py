import numpy as np
import pytest

from simgen.dataset.manifest import file_sha256
from simgen.dataset.npz import read_npz, write_npz


def test_same_arrays_same_bytes(tmp_path):
    arrays = {"a/depth": np.random.default_rng(0).random((40, 30), dtype=np.float32), "names": np.array(["mug", "can"])}
    write_npz(tmp_path / "x.npz", arrays)
    write_npz(tmp_path / "y.npz", dict(reversed(list(arrays.items()))))
    assert file_sha256(tmp_path / "x.npz") == file_sha256(tmp_path / "y.npz")
    back = read_npz(tmp_path / "x.npz")
    assert np.array_equal(back["a/depth"], arrays["a/depth"]) and list(back["names"]) == ["mug", "can"]


def test_object_arrays_refused_and_nothing_left_behind(tmp_path):
    with pytest.raises(TypeError, match="dtype object"):
        write_npz(tmp_path / "bad.npz", {"x": np.array([{"a": 1}], dtype=object)})
    assert list(tmp_path.iterdir()) == []


def test_a_corrupt_file_is_named_not_a_zlib_traceback(tmp_path):
    from simgen.dataset.npz import CorruptFileError

    path = tmp_path / "x.npz"
    write_npz(path, {"depth": np.random.default_rng(0).random((200, 200), dtype=np.float32)})
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptFileError, match="x.npz: corrupt"):
        read_npz(path)
    path.write_bytes(bytes(raw[: len(raw) // 3]))
    with pytest.raises(CorruptFileError, match="x.npz: corrupt"):
        read_npz(path)
    with pytest.raises(FileNotFoundError):
        read_npz(tmp_path / "missing.npz")
