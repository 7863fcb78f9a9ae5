#!/usr/bin/env bash
# Issue 37's training rows: the cpu default trained on the flow estimated from the exported depth
# (data/estimated, made as results/cpu/real_path.md says), one seed after another; resumable (a
# finished run is skipped by the trainer, a stopped one resumes where it stopped).
#   bash scripts/estflow_runs.sh NAME SEED [SEED ...] [-- extra overrides]
# Runs: runs/slide_collide-cpu/densephysnet-NAME-e7-s<SEED>; logs: runs/logs/NAME-s<SEED>.log.
# The exact-flow counterparts are the default's own runs (densephysnet-e7-s<SEED>); compare with
# scripts/real_path_training.py (its command is at the top of results/cpu/real_path_training.md).
main() {
  set -euo pipefail
  cd "$(dirname "$0")/.."
  PY=${DENSEPHYS_PYTHON:-.venv/bin/python}
  name=$1; shift
  seeds=(); extra=()
  while [ $# -gt 0 ]; do
    if [ "$1" = "--" ]; then shift; extra=("$@"); break; fi
    seeds+=("$1"); shift
  done
  [ -d data/estimated/slide_collide-cpu/train ] || { echo "data/estimated/slide_collide-cpu is missing: make it as results/cpu/real_path.md says" >&2; exit 2; }
  mkdir -p runs/logs
  for seed in "${seeds[@]}"; do
    run=slide_collide-cpu/densephysnet-$name-e7-s$seed
    echo "[estflow] $(date -u +%H:%M:%S) $run ${extra[*]:-}"
    "$PY" -m densephys.train env=slide_collide data_dir=data/estimated train.seed="$seed" probe.curve=true \
      logger.mode=offline train.progress=false run_name="$run" "${extra[@]}" > "runs/logs/$name-s$seed.log" 2>&1 \
      || echo "[estflow] $run failed: see runs/logs/$name-s$seed.log"
  done
}

main "$@"; exit $?
