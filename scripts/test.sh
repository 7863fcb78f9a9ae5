#!/usr/bin/env bash
# The test suite: set-up (idempotent), then pytest (slow tests excluded; `bash scripts/test.sh -m slow` runs them).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m pytest -p no:cacheprovider "$@"
