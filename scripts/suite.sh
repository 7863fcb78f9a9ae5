#!/usr/bin/env bash
# The whole evaluation suite at one scale, resumable: rerun it after an interruption and it trains
# only what is missing, then re-tabulates results/<scale>/. In order: decoding (paper 4.1), planning
# (4.3, which needs only the decoding runs, so it comes before the long trainings), ablation and
# materials (4.2), the novel task (4.4, which reuses the decoding and ablation runs) and more objects
# (4.4), then exploration (beyond the paper; it reads the decoding runs). DENSEPHYS_EXPERIMENTS="decoding planning" runs a subset. Arguments go to every
# `python -m densephys.evaluate` call, e.g.
#   nohup bash scripts/suite.sh experiment.jobs=2 train.progress=false > logs/suite.log 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PY=${DENSEPHYS_PYTHON:-.venv/bin/python}
for exp in ${DENSEPHYS_EXPERIMENTS:-decoding planning ablation materials novel_task objects exploration}; do
  "$PY" -m densephys.evaluate experiment=$exp "$@"
done
