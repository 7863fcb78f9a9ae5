#!/usr/bin/env bash
# How long training sits at zero flow, with and without a remedy (issue 11): the cpu model of
# 2026-12-16 (memory=warp, no observed flow: the default the README's plateau table was measured on) trained for one epoch (125 steps of 16 sequences) at seeds 0-2, plain MSE and with the
# object pixels weighted (model.object_weight=5), no probe; then a table of the step where the
# training flow MSE first fell below 0.9 of zero flow's (metrics.json "zero_flow_plateau").
# Runs go to runs/plateau/ and are reused (resumable); arguments go to every run, e.g.
#   bash scripts/plateau.sh train.num_threads=2
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PY=${DENSEPHYS_PYTHON:-.venv/bin/python}
for w in 1 5; do
  for s in 0 1 2; do
    "$PY" -m densephys.train env=slide_collide train.epochs=1 train.seed=$s \
      probe.enabled=false train.progress=false model.object_weight=$w \
      model.memory=warp model.observed_flow=false \
      run_dir=runs run_name=plateau/object_weight$w-s$s "$@"
  done
done
"$PY" - <<'EOF'
import json
from pathlib import Path

print("| object_weight | seed | left zero flow at step | flow ratio at the last logged step | val EPE ratio |")
print("|---|---|---|---|---|")
for w in (1, 5):
    for s in (0, 1, 2):
        folder = Path(f"runs/plateau/object_weight{w}-s{s}")
        m = json.loads((folder / "metrics.json").read_text())
        h = json.loads((folder / "history.json").read_text())["train"]
        step = m["zero_flow_plateau"]["left_at_step"]
        print(f"| {w} | {s} | {step if step is not None else '> ' + str(m['global_step'])} | "
              f"{h[-1]['flow_ratio']:.3f} (step {h[-1]['step']}) | {m['val']['epe_ratio']:.3f} |")
EOF
