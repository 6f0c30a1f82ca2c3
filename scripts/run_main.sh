#!/usr/bin/env bash
# The README's first command: set everything up, then run the main job on its embedded default.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python scripts/main.py "$@"
