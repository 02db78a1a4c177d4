#!/usr/bin/env bash
# Set up .venv and run the main job on the logs shipped in data/. Run again, it replaces its
# earlier report (out/demo by default: --overwrite; the command alone refuses a folder in use).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/graph-estimation demo --overwrite "$@"
