#!/usr/bin/env bash
# Sets up the machine (scripts/setup.sh) and runs the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export PYOPENGL_PLATFORM=egl
exec .venv/bin/python -m pytest "$@"
