#!/usr/bin/env bash
# The main job on its laptop-size default: set-up (idempotent), then
#   python -m densephys.train env=slide_collide [hydra overrides...]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if [ "$#" -eq 0 ]; then set -- env=slide_collide; fi
exec .venv/bin/python -m densephys.train "$@"
