#!/usr/bin/env bash
# Early warning for upstream breaks: builds a throw-away environment from the NEWEST releases
# that pyproject.toml allows (ignoring requirements.lock), installs the project into it and runs
# the test suite there. It prints which packages would move relative to the lock. Nothing in the
# repository or in .venv changes.
#
#   bash scripts/check_latest.sh                   # the whole suite (about 2 minutes on 2 cores)
#   bash scripts/check_latest.sh tests/assets -x   # arguments go to pytest
#
# Exit status: pytest's. Green: `bash scripts/update_lock.sh --upgrade` may take the new versions.
# Red: a new release breaks us; fix the code or tighten the range in pyproject.toml before users
# meet it.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_uv.sh

tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
echo "[check_latest] resolving the newest allowed versions"
"$UV" pip compile -q pyproject.toml --extra dev --upgrade --find-links "$FIND_LINKS" \
  "${LOCK_TARGET[@]}" --no-header --no-annotate -o "$tmp/latest.txt"
python3 - requirements.lock "$tmp/latest.txt" <<'PY'
import re, sys
def pins(path):
    out = {}
    for line in open(path).read().splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+)==([^ \\;]+)", line)
        if m:
            out[m.group(1).lower()] = m.group(2)
    return out
locked, latest = pins(sys.argv[1]), pins(sys.argv[2])
moved = [(n, locked.get(n, "-"), latest.get(n, "-")) for n in sorted(set(locked) | set(latest))
         if locked.get(n) != latest.get(n)]
print(f"[check_latest] {len(moved)} of {len(latest)} packages differ from requirements.lock"
      + "".join(f"\n  {n}: {a} -> {b}" for n, a, b in moved))
PY
"$UV" venv -q --python "$PY" "$tmp/venv"
"$UV" pip sync -q --python "$tmp/venv/bin/python" --find-links "$FIND_LINKS" "$tmp/latest.txt"
"$UV" pip install -q --python "$tmp/venv/bin/python" --no-deps --no-build-isolation -e .
export PYOPENGL_PLATFORM=egl
echo "[check_latest] running the tests against the newest versions"
"$tmp/venv/bin/python" -m pytest -p no:cacheprovider "${@:--q}"
