#!/usr/bin/env bash
# GPU readiness check, for a machine with an NVIDIA GPU (prepared; not yet run on one, see README).
# Prints training frames/s of the paper-size model (160x160, 50 blocks) in float32, then one
# smoke-size main job with bf16 autocast on the GPU; with more than one GPU, also a 2-rank torchrun
# smoke job (nccl, BatchNorm as SyncBatchNorm) and a one-process against 2-rank comparison of the
# trained parameters (GroupNorm; docs/distributed.md). About 5 minutes (7 with two GPUs).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PY=.venv/bin/python
OUTDIR="${OUT:-/tmp}"
"$PY" -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))"
"$PY" -m densephys.bench model "scales=[paper,cpu]" device=cuda iters=5 "json=${OUT:-.}/gpu_bench_model.json"
SMOKE=(env=slide_collide scale=smoke train.device=cuda logger.mode=disabled train.progress=false
       run_dir="$OUTDIR/gpu_check_runs" data_dir="$OUTDIR/gpu_check_data")
"$PY" -m densephys.train "${SMOKE[@]}" train.amp=bf16

GPUS=$("$PY" -c "import torch; print(torch.cuda.device_count())")
if [ "$GPUS" -lt 2 ]; then
  echo "gpu_check: $GPUS GPU: the 2-rank torchrun check needs two (skipped)"
  exit 0
fi
TORCHRUN=("$PY" -m torch.distributed.run --standalone --nproc_per_node=2 -m densephys.train)
# the paper's normalisation (BatchNorm -> SyncBatchNorm under nccl)
"${TORCHRUN[@]}" "${SMOKE[@]}" run_name=ddp-batchnorm train.epochs=2
# 2 ranks x 2 sequences against 1 process x 4: the same parameters, to GPU float tolerance
"$PY" -m densephys.train "${SMOKE[@]}" run_name=one-gpu model.norm=group train.epochs=2 probe.enabled=false
"${TORCHRUN[@]}" "${SMOKE[@]}" run_name=two-gpus model.norm=group train.epochs=2 probe.enabled=false
"$PY" - "$OUTDIR/gpu_check_runs" <<'PYEOF'
import sys, torch
from densephys.training.folders import load_checkpoint
a, b = (load_checkpoint(f"{sys.argv[1]}/{name}/checkpoint.pt") for name in ("one-gpu", "two-gpus"))
worst = max(float((a["model"][k].float() - b["model"][k].float()).abs().max()) for k in a["model"])
print(f"gpu_check: 1 GPU vs 2 ranks, largest parameter difference {worst:.2e} (steps {a['global_step']}, {b['global_step']})")
assert a["global_step"] == b["global_step"] and worst < 1e-3, "2 ranks did not train the one-process parameters"
PYEOF
