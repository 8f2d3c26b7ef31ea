#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment at <repo>/.venv.
# Reused when its stamp matches the hash of pyproject.toml and the Python version;
# otherwise (re)installs the pinned dependencies. Source it or run it; prints the venv path.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$repo/.venv"
py="${PRONG_PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
want="$( (cat "$repo/pyproject.toml"; "$py" -c 'import sys; print(sys.version)') | sha256sum | cut -d' ' -f1)"
have="$(cat "$venv/.prong-stamp" 2>/dev/null || true)"
if [ "$want" != "$have" ] || [ ! -x "$venv/bin/python" ]; then
  echo "[ensure_venv] setting up $venv (pinned deps from pyproject.toml)" >&2
  [ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade "pip==26.3" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$repo[dev]" >&2
  echo "$want" > "$venv/.prong-stamp"
fi
echo "$venv"
