#!/usr/bin/env bash
# Sets up a fresh machine: system libraries for offscreen EGL rendering and open3d, then a
# virtual environment in .venv holding exactly what requirements.lock pins (every direct and
# transitive dependency, version and sha256), and the project itself, editable.
#
# Nothing is resolved here: the lock is installed as written, so a fresh machine next month gets
# the same packages as this one today. uv, the installer, is itself pinned with hashes in
# requirements-bootstrap.lock and kept in .tools/. Regenerate the locks with
# scripts/update_lock.sh; try the newest allowed releases with scripts/check_latest.sh.
#
# Idempotent: a re-run installs nothing unless a lock file or pyproject.toml changed.
# Environment: PYTHON (default python3, must be 3.11: the lock is for CPython 3.11 on x86_64
# Linux with glibc >= 2.35), TORCH_FIND_LINKS (a folder or page holding the torch 2.13.0+cpu
# wheel; default /opt/wheels, where this project's machines keep it).
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
for pkg in libegl1 libgl1-mesa-dri libusb-1.0-0 libgomp1; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "[setup] apt-get install ${need_apt[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

source scripts/_uv.sh

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  "$UV" venv -q --python "$PY" .venv
fi
stamp=.venv/.installed-$(cat requirements.lock pyproject.toml | sha256sum | cut -c1-16)
if [ ! -f "$stamp" ]; then
  echo "[setup] installing requirements.lock into .venv, then the project (editable)"
  rm -f .venv/.installed-*
  "$UV" pip sync -q --python .venv/bin/python --require-hashes --find-links "$FIND_LINKS" requirements.lock
  # The build backend (setuptools) comes from the lock too: no unpinned build environment.
  "$UV" pip install -q --python .venv/bin/python --no-deps --no-build-isolation -e .
  touch "$stamp"
fi
