"""simgen generate --backend ray: the same bytes as the process backend, resume, clear address errors.

One local Ray instance (2 CPUs) serves the module: it is started by ``ray_backend.connect``, the
function ``generate_dataset`` uses to start its own, and ``generate_dataset`` then runs on it.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
from pathlib import Path

import pytest
import yaml

from conftest import tiny
from simgen.cli import main
from simgen.config import as_plain_dict
from simgen.dataset import layout
from simgen.generate import generate_dataset

SEED = 23
SCENES = 3
_DRIVER_ENV = dict(os.environ)


def _free_port() -> int:
    """A local TCP port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_bad_address_is_named_before_anything_is_written(tmp_path, capsys):
    from simgen.ray_backend import RayBackendError, check_address

    out = tmp_path / "o"
    port = _free_port()
    code = main(["generate", "--scene", "scenes/tabletop.yaml", "--num-scenes", "1", "--out", str(out),
                 "--backend", "ray", "--address", f"127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 2
    assert f"--address 127.0.0.1:{port}: no Ray cluster answers there" in err and "ray start --head" in err
    assert not (out / layout.MANIFEST).exists()
    with pytest.raises(RayBackendError, match="expected HOST:PORT"):
        check_address("headnode")
    with pytest.raises(RayBackendError, match=r"ray\[client\]"):
        check_address("ray://headnode:10001")
    assert main(["generate", "--scene", "scenes/tabletop.yaml", "--num-scenes", "1", "--out", str(out),
                 "--address", f"127.0.0.1:{port}"]) == 2
    assert "needs --backend ray" in capsys.readouterr().err


@pytest.fixture(scope="module")
def ray_session():
    from simgen import ray_backend

    session = ray_backend.connect(workers=2, address=None)
    assert session.owned and session.cluster_cpus == 2
    yield session
    session.close()


def test_workers_run_single_threaded_with_the_drivers_gl_platform(ray_session):
    import ray

    from simgen.ray_backend import worker_env_vars

    @ray.remote(num_cpus=1)
    def environment():
        return {k: os.environ.get(k) for k in ("LP_NUM_THREADS", "OMP_NUM_THREADS", "PYOPENGL_PLATFORM")}

    assert ray.get(environment.remote()) == {"LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYOPENGL_PLATFORM": "egl"}
    assert worker_env_vars()["PYOPENGL_PLATFORM"] == os.environ["PYOPENGL_PLATFORM"] == "egl"  # conftest sets it
    # The local instance inherited them at its start; the driver's own environment is as it was.
    assert {k: os.environ.get(k) for k in ("LP_NUM_THREADS", "OMP_NUM_THREADS")} == \
        {k: _DRIVER_ENV.get(k) for k in ("LP_NUM_THREADS", "OMP_NUM_THREADS")}


@pytest.fixture(scope="module")
def both(tmp_path_factory, cache_dir, ray_session):
    """The same tiny dataset from the process backend (1 worker) and from Ray (2 workers)."""
    root = tmp_path_factory.mktemp("ray_vs_process")
    # Two categories keep the collision shapes quick to make: a mug (a V-HACD decomposition,
    # shipped to the workers) and a can (a hull).
    recipe = tiny("tabletop", objects__categories=("mug", "can"))
    generate_dataset(recipe, root / "process", SCENES, SEED, workers=1, cache_dir=cache_dir, progress=False)
    generate_dataset(recipe, root / "ray", SCENES, SEED, workers=2, cache_dir=cache_dir, progress=False, backend="ray")
    return root / "process", root / "ray", recipe


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes()
            for sub in (layout.OBSERVATIONS, layout.GROUND_TRUTH, layout.PRIORS) for p in sorted((root / sub).rglob("*"))
            if p.is_file()}


def test_ray_writes_the_bytes_of_the_process_backend(both):
    process, ray_out, _ = both
    a, b = _files(process), _files(ray_out)
    assert sorted(a) == sorted(b) and len([k for k in a if k.startswith(layout.OBSERVATIONS)]) == SCENES
    assert [k for k in a if a[k] != b[k]] == []
    ma, mb = (json.loads((d / layout.MANIFEST).read_text()) for d in (process, ray_out))
    assert ma["scenes"] == mb["scenes"] and mb["status"] == "complete"
    assert ma["statistics"]["objects"] == mb["statistics"]["objects"]
    run = mb["runs"][-1]
    assert run["options"]["backend"] == "ray" and run["options"]["address"] is None and run["options"]["workers"] == 2
    assert ma["runs"][-1]["options"]["backend"] == "process"
    assert 1 <= len(run["ray"]["workers_seen"]) <= 2 and run["finished"] is not None
    assert not list(ray_out.rglob(".tmp-*"))


def test_resume_under_ray_rewrites_a_deleted_scene(both, tmp_path, cache_dir, capsys):
    process, ray_out, recipe = both
    out = tmp_path / "copy"
    shutil.copytree(ray_out, out)
    lost = layout.observation_path(out, 1)
    lost.unlink()
    recipe_file = tmp_path / "r.yaml"
    recipe_file.write_text(yaml.safe_dump(as_plain_dict(recipe)))
    with pytest.warns(UserWarning, match="scene_000001"):
        code = main(["generate", "--scene", str(recipe_file), "--num-scenes", str(SCENES), "--out", str(out),
                     "--seed", str(SEED), "--workers", "2", "--backend", "ray", "--resume", "--cache-dir", str(cache_dir)])
    assert code == 0
    stdout = capsys.readouterr().out
    # Only the summary on stdout: Ray's and the workers' output (PyBullet's banner) go to stderr.
    assert stdout.startswith("Generated 1 scenes") and stdout.count("\n") == 1, stdout
    assert lost.read_bytes() == layout.observation_path(process, 1).read_bytes()
    manifest = json.loads((out / layout.MANIFEST).read_text())
    assert manifest["status"] == "complete" and manifest["scenes"] == json.loads((process / layout.MANIFEST).read_text())["scenes"]
    run = manifest["runs"][-1]
    assert run["scenes_written"] == [1] and list(run["scenes_rewritten"]) == ["scene_000001"]
    assert run["options"]["backend"] == "ray" and run["options"]["resume"] is True
