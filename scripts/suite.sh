#!/usr/bin/env bash
# The evaluation suite (decoding, ablation, materials) at one scale, resumable: rerun it after an
# interruption and it trains only what is missing, then re-tabulates results/<scale>/.
# Arguments go to every `python -m densephys.evaluate` call, e.g.
#   nohup bash scripts/suite.sh experiment.jobs=2 train.progress=false > logs/suite.log 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PY=${DENSEPHYS_PYTHON:-.venv/bin/python}
for exp in decoding ablation materials; do
  "$PY" -m densephys.evaluate experiment=$exp "$@"
done
