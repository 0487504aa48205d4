# Shared by setup.sh, update_lock.sh and check_latest.sh (sourced, not run): the pinned uv from
# requirements-bootstrap.lock in .tools/, the torch wheel location and the lock's target platform.
# Expects the working directory to be the repository root.

PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
  echo "[uv] error: $PY is Python $("$PY" -c 'import platform; print(platform.python_version())'); requirements.lock is for Python 3.11 (set PYTHON=...)" >&2
  exit 1
fi
FIND_LINKS=${TORCH_FIND_LINKS:-/opt/wheels}
case "$FIND_LINKS" in
  http://*|https://*) ;;
  *) if ! ls "$FIND_LINKS"/torch-2.13.0+cpu-*.whl >/dev/null 2>&1; then
       echo "[uv] error: no torch-2.13.0+cpu wheel in $FIND_LINKS; set TORCH_FIND_LINKS to a folder or page that has it" >&2
       exit 1
     fi ;;
esac
export UV_PYTHON_DOWNLOADS=never UV_NO_PROGRESS=1
#: The platform the lock is resolved for: CPython 3.11 on x86_64 Linux with glibc >= 2.35
#: (open3d 0.20 ships manylinux_2_35 wheels only).
LOCK_TARGET=(--python-version 3.11 --python-platform x86_64-manylinux_2_35)

tools_stamp=.tools/.installed-$(sha256sum requirements-bootstrap.lock | cut -c1-16)
if [ ! -f "$tools_stamp" ]; then
  echo "[uv] installing uv into .tools (requirements-bootstrap.lock)"
  rm -rf .tools
  "$PY" -m venv .tools
  .tools/bin/python -m pip install -q --disable-pip-version-check --no-deps --require-hashes \
    -r requirements-bootstrap.lock
  touch "$tools_stamp"
fi
UV=$PWD/.tools/bin/uv
