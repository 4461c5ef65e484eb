#!/usr/bin/env bash
# One command for a newcomer: set everything up, then run the main job (the end-to-end demo).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/reranker demo "$@"
