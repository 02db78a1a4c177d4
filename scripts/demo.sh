#!/usr/bin/env bash
# Set up .venv and run the main job on the logs shipped in data/.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/graph-estimation demo "$@"
