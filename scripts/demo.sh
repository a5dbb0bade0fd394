#!/usr/bin/env bash
# Fresh machine -> the main job:  bash scripts/demo.sh [--seconds 5] [--out demo_out]
# Sets up the venv like run_tests.sh, runs sim_plant + controller (shipped configs) in closed loop,
# prints the settling metrics and writes a PNG plot.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$PY" "$REPO_DIR/scripts/demo_closed_loop.py" "$@"
