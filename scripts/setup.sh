#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment in .venv and install the package into it.
# Usage: scripts/setup.sh [EXTRAS]   e.g. scripts/setup.sh test
#
# The interpreter: $PYTHON if set, else the first of python3, python3.11, python3.12 and
# python3.13 that is Python 3.11 or newer (the default python3 first: the one the user
# knows). A .venv of an older Python is made again (to switch a 3.11+ .venv to another
# interpreter, remove .venv). The install is skipped when .venv already holds it for this
# pyproject.toml and these extras (a stamp in .venv), so a second run needs no package index.
set -euo pipefail
cd "$(dirname "$0")/.."

new_enough() { "$1" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; }

python=""
if [ -n "${PYTHON:-}" ]; then  # asked for: that one, or an error
  if ! command -v "$PYTHON" >/dev/null 2>&1 || ! new_enough "$PYTHON"; then
    echo "setup: PYTHON=$PYTHON is not a Python 3.11 or newer" >&2
    exit 1
  fi
  python="$PYTHON"
fi
for candidate in python3 python3.11 python3.12 python3.13; do
  [ -n "$python" ] && break
  if command -v "$candidate" >/dev/null 2>&1 && new_enough "$candidate"; then
    python="$candidate"
  fi
done
if [ -z "$python" ]; then
  found="$(command -v python3 >/dev/null 2>&1 && python3 --version 2>&1 || echo "no python3")"
  echo "graph-estimation needs Python 3.11 or newer (found: $found); set PYTHON=/path/to/python3.11" >&2
  exit 1
fi

if [ -e .venv ] && ! new_enough .venv/bin/python; then
  echo "setup: .venv is not a Python 3.11+ environment; making it again with $python" >&2
  rm -rf .venv
fi
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
  .venv/bin/python -m pip install --quiet --upgrade pip
fi

spec="."
extra="${1:-}"
[ -n "$extra" ] && spec=".[$extra]"
stamp=".venv/.graph-estimation-installed"  # "<sha256 of pyproject.toml> <extras installed>"
hash="$(.venv/bin/python -c 'import hashlib; print(hashlib.sha256(open("pyproject.toml", "rb").read()).hexdigest())')"
# -I: the import must come from the install, not from this folder.
if [ -f "$stamp" ] && .venv/bin/python -I -c 'import graph_estimation, gtsam, pinocchio' 2>/dev/null; then
  read -r had_hash had_extras < "$stamp" || true
  if [ "$had_hash" = "$hash" ] && { [ -z "$extra" ] || [[ " ${had_extras:-} " == *" $extra "* ]]; }; then
    exit 0  # installed already, for this pyproject.toml and these extras
  fi
fi
echo "setup: installing graph-estimation${extra:+ with [$extra]} and its dependencies into .venv" >&2
.venv/bin/python -m pip install --quiet -e "$spec"
echo "$hash $extra" > "$stamp"
