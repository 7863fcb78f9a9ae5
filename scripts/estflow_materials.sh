#!/usr/bin/env bash
# Issue 37's materials rows ("within 10 points"): per seed, DensePhysNet on env materials trained on
# the simulator's exact flow and on the flow estimated from the exported depth (data/estimated,
# made as results/cpu/real_path.md says), each then scored for material accuracy as the materials
# experiment scores its runs (scripts/materials_accuracy.py: the linear SVM on R_p / R_v, kept in
# the run's record). Resumable: a run with its metrics.json is not trained again (and numbers kept
# in its record are not computed again), a stopped one resumes from its checkpoint.
#   bash scripts/estflow_materials.sh SEED [SEED ...] [-- extra overrides, e.g. train.num_threads=1]
# Runs: the materials experiment's own run (its run_overrides for the scale, its default run name:
# runs/materials-cpu/densephysnet-e14-s<SEED>, so `python -m densephys.evaluate experiment=materials`
# reuses it) and runs/materials-cpu/densephysnet-estflow-e14-s<SEED> (data_dir=data/estimated);
# logs: runs/logs/materials-{exact,estflow}-s<SEED>.log. The table: scripts/real_path_training.py
# --materials-exact <records> --materials-estimated <records> (the records this prints).
# Environment: DENSEPHYS_SCALE (cpu), DENSEPHYS_DATA (data), DENSEPHYS_ESTIMATED (data/estimated),
# DENSEPHYS_RESULTS (results: the records' root), DENSEPHYS_LOGS (runs/logs), DENSEPHYS_PYTHON.

# the experiment's run overrides for a scale, one a line (conf/experiment/materials.yaml)
run_overrides() {
  "$PY" -c 'import sys
from densephys.compose import compose
print("\n".join(compose("evaluate", ["experiment=materials"]).experiment.run_overrides.get(sys.argv[1]) or []))' "$1"
}

# "<run_dir> <run_name>" of a run config
run_of() {
  "$PY" -c 'import sys
from densephys.compose import compose
c = compose("config", sys.argv[1:]); print(c.run_dir, c.run_name)' "$@"
}

train_and_score() {  # kind run_dir run_name overrides...
  local kind=$1 dir=$2 name=$3; shift 3
  echo "[estflow-materials] $(date -u +%H:%M:%S) $kind $dir/$name"
  if [ -f "$dir/$name/metrics.json" ]; then  # finished (the trainer would only redo its final evaluation)
    echo "[estflow-materials] $dir/$name is finished: not trained again"
    "$PY" scripts/materials_accuracy.py "$dir/$name" --results "$results" || echo "[estflow-materials] scoring $dir/$name failed"
  elif "$PY" -m densephys.train logger.mode=offline train.progress=false "$@" run_name="$name" \
      > "$logs/materials-$kind-s$seed.log" 2>&1; then
    "$PY" scripts/materials_accuracy.py "$dir/$name" --results "$results" \
      || echo "[estflow-materials] scoring $dir/$name failed"
  else
    echo "[estflow-materials] $dir/$name failed: see $logs/materials-$kind-s$seed.log"
  fi
}

main() {
  set -euo pipefail
  cd "$(dirname "$0")/.."
  PY=${DENSEPHYS_PYTHON:-.venv/bin/python}
  scale=${DENSEPHYS_SCALE:-cpu}; data=${DENSEPHYS_DATA:-data}; estimated=${DENSEPHYS_ESTIMATED:-data/estimated}
  results=${DENSEPHYS_RESULTS:-results}; logs=${DENSEPHYS_LOGS:-runs/logs}
  seeds=(); extra=()
  while [ $# -gt 0 ]; do
    if [ "$1" = "--" ]; then shift; extra=("$@"); break; fi
    seeds+=("$1"); shift
  done
  [ ${#seeds[@]} -gt 0 ] || { echo "usage: bash scripts/estflow_materials.sh SEED [SEED ...] [-- overrides]" >&2; exit 2; }
  for d in "$data/materials-$scale" "$estimated/materials-$scale"; do
    [ -d "$d/train" ] && [ -d "$d/test" ] || { echo "$d/{train,test} is missing: make it as results/cpu/real_path.md says" >&2; exit 2; }
  done
  mapfile -t over < <(run_overrides "$scale")
  mkdir -p "$logs"
  for seed in "${seeds[@]}"; do
    args=(env=materials model=densephysnet scale="$scale" "${over[@]}" train.seed="$seed" "${extra[@]}")
    read -r dir name < <(run_of "${args[@]}" data_dir="$data")
    train_and_score exact "$dir" "$name" "${args[@]}" data_dir="$data"
    train_and_score estflow "$dir" "${name/densephysnet-/densephysnet-estflow-}" "${args[@]}" data_dir="$estimated"
  done
}

main "$@"; exit $?
