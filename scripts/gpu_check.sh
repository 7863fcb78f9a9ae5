#!/usr/bin/env bash
# GPU readiness check, for a machine with an NVIDIA GPU (prepared; not yet run on one, see README).
# Prints training frames/s of the paper-size model (160x160, 50 blocks) in float32, then one
# smoke-size main job with bf16 autocast on the GPU. About 5 minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PY=.venv/bin/python
"$PY" -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))"
"$PY" -m densephys.bench model "scales=[paper,cpu]" device=cuda iters=5 "json=${OUT:-.}/gpu_bench_model.json"
"$PY" -m densephys.train env=slide_collide scale=smoke train.device=cuda train.amp=bf16 logger.mode=disabled \
  run_dir="${OUT:-/tmp}/gpu_check_runs" data_dir="${OUT:-/tmp}/gpu_check_data" train.progress=false
