#!/usr/bin/env bash
# The representation issue's levers on learning curves (issue 33): the cpu main job with the
# per-epoch probe (probe.curve=true) for each lever at one seed, run after run; resumable (a run
# that finished is skipped by the trainer, one stopped mid-epoch resumes where it stopped).
#   bash scripts/levers.sh SEED [LEVER ...] [-- extra overrides]
# LEVER is one of: default ev cos evcos bn wi evwi ex om exom pa pi piev obs uni view depth nonorm sup suppa suppi supev len sub subom kind subkind kindshared kindspeed subkindobs subkindobsuni avg kindavg data8k data8k-e5 estflow-piev (pa: the previous action modulates R_v; pi: the last push's type and speed as encoder inputs; piev: pi with the evidence memory, the default since 2026-12-23; obs: the default's memory moved by the observed flow; uni: the default's memory with every step weighed alike (model.evidence_confidence=uniform); view: the motion half also reads this frame's R_v (model.predictor_view); depth: the motion half also reads this frame's depth, the outline without the motion (model.predictor_depth); nonorm: no normalisation layers (model.norm=none); sup: the supervised upper bound, labels in the loss; suppa / suppi: sup with pa / pi, on the default of their day; supev: sup on today's default; len: the observed motion's length as one more encoder channel (model.observed_length); sub: the sub-pixel flow head, one flow per input pixel of each 2x2 cell instead of the bilinear upsampling of the cells' flow (model.flow_head=subpixel); subom: sub with each object's mean flow error weighing 4x more (model.object_mean_weight=4, the om lever of 2026-12-21 on the default of its day); kind: the evidence memory's channels in two halves, the first fed only after a push, the second only after a collision (model.evidence_by_kind); subkind: sub and kind together; kindshared: kind with the first 16 of the 32 channels fed at every step as in the default, only the other 16 split by kind (model.evidence_shared_channels=16); kindspeed: the evidence memory's channels in one group per slide speed and one for collisions, 6 channels each, the first 2 fed at every step (model.evidence_kinds=speed model.evidence_shared_channels=2), each kind's motion apart as the exact-motion oracle reads it; subkindobs: today's default (subkind, since 2026-12-25) with its memory moved by the observed flow (model.memory_motion=observed; obs on today's default); subkindobsuni: subkindobs with every step weighed alike (model.evidence_confidence=uniform: uni on today's default, moved by the observed flow); avg: R_p is the running mean over the steps of the evidence memory's mean, the probe's steps-averaged read-out inside the network (model.evidence_average=true); kindavg: kind and avg together; data8k: 4x the training sequences at about equal steps (scale=cpu_long's 8000, 2 epochs: 2000 steps against 1750; train.lr_decay=0.6 so that the learning rate ends near the default's 7th epoch's, 0.6 against 0.53 of 1e-3, and averages as much, 0.80 against 0.75; run runs/slide_collide-cpu_long/densephysnet-e2-s<SEED>, the config's own name); data8k-e5: the same 8000 sequences for 5 epochs, 5000 steps (2.9x the default's), train.lr_decay=0.85 so that the last epoch's learning rate (0.52 of 1e-3) and the mean (0.74) are the default's (0.53, 0.74); run runs/slide_collide-cpu_long/densephysnet-e5-s<SEED>; estflow-piev: today's default trained on the flow estimated from the exported depth, data/estimated, issue 37's rows, made as results/cpu/real_path.md says) (default ev cos bn when none is named); wi and evwi
# (what-if supervision, 3 what-ifs per step) read their own dataset, data/wi3 (collected on first use). Two queues in parallel on the
# 2-core machine: `bash scripts/levers.sh 0 -- train.num_threads=1 &` and the same with seed 1.
# Runs: runs/slide_collide-cpu/densephysnet-<lever>-e7-s<SEED>; logs: runs/logs/<lever>-s<SEED>.log.
# Compare with: .venv/bin/python scripts/curves.py runs/slide_collide-cpu/densephysnet-*-e7-s*
# The body is one function called on the last line: bash reads a running script from its file as
# it goes, and a function is read whole before it runs, so an edit while a queue runs is safe.
main() {
  set -euo pipefail
  cd "$(dirname "$0")/.."
  PY=${DENSEPHYS_PYTHON:-.venv/bin/python}
  seed=$1; shift
  levers=(); extra=()
  while [ $# -gt 0 ]; do
    if [ "$1" = "--" ]; then shift; extra=("$@"); break; fi
    levers+=("$1"); shift
  done
  [ ${#levers[@]} -gt 0 ] || levers=(default ev cos bn)
  mkdir -p runs/logs
  for lever in "${levers[@]}"; do
    name=slide_collide-cpu/densephysnet-$lever-e7-s$seed
    case $lever in
      default) over=() ;;
      bn) over=(model.norm=batch) ;;
      ev) over=(model.memory=evidence) ;;
      cos) over=(train.lr_schedule=cosine train.lr_min=1e-5) ;;
      evcos) over=(model.memory=evidence train.lr_schedule=cosine train.lr_min=1e-5) ;;
      wi) over=(data_dir=data/wi3 env.task.what_if_actions=3) ;;
      evwi) over=(data_dir=data/wi3 env.task.what_if_actions=3 model.memory=evidence) ;;
      ex) over=(model.expected_flow=true) ;;
      om) over=(model.object_mean_weight=4.0) ;;
      exom) over=(model.expected_flow=true model.object_mean_weight=4.0) ;;
      pa) over=(model.previous_action=true) ;;
      pi) over=(model.push_input=true) ;;
      piev) over=(model.push_input=true model.memory=evidence) ;;
      obs) over=(model.memory_motion=observed) ;;
      uni) over=(model.evidence_confidence=uniform) ;;
      view) over=(model.predictor_view=true) ;;
      depth) over=(model.predictor_depth=true) ;;
      nonorm) over=(model.norm=none) ;;
      sup) over=(model.property_head_weight=1.0) ;;
      suppa) over=(model.property_head_weight=1.0 model.previous_action=true) ;;
      suppi) over=(model.property_head_weight=1.0 model.push_input=true) ;;
      supev) over=(model.property_head_weight=1.0) ;;
      len) over=(model.observed_length=true) ;;
      sub) over=(model.flow_head=subpixel) ;;
      subom) over=(model.flow_head=subpixel model.object_mean_weight=4.0) ;;
      kind) over=(model.evidence_by_kind=true) ;;
      subkind) over=(model.flow_head=subpixel model.evidence_by_kind=true) ;;
      kindshared) over=(model.evidence_by_kind=true model.evidence_shared_channels=16) ;;
      subkindobs) over=(model.memory_motion=observed) ;;
      subkindobsuni) over=(model.memory_motion=observed model.evidence_confidence=uniform) ;;
      avg) over=(model.evidence_average=true) ;;
      kindavg) over=(model.evidence_by_kind=true model.evidence_average=true) ;;
      kindspeed) over=(model.evidence_by_kind=true model.evidence_kinds=speed model.evidence_shared_channels=2) ;;
      data8k) over=(scale=cpu_long train.epochs=2 train.lr_decay=0.6); name=slide_collide-cpu_long/densephysnet-e2-s$seed ;;
      data8k-e5) over=(scale=cpu_long train.epochs=5 train.lr_decay=0.85); name=slide_collide-cpu_long/densephysnet-e5-s$seed ;;
      estflow-piev) over=(data_dir=data/estimated)
        [ -d data/estimated/slide_collide-cpu/train ] \
          || { echo "data/estimated/slide_collide-cpu is missing: make it as results/cpu/real_path.md says" >&2; exit 2; } ;;
      *) echo "unknown lever '$lever' (expected default, bn, ev, cos, evcos, wi, evwi, ex, om, exom, pa, pi, piev, obs, uni, view, depth, nonorm, sup, suppa, suppi, supev, len, sub, subom, kind, subkind, kindshared, kindspeed, subkindobs, subkindobsuni, avg, kindavg, data8k, data8k-e5 or estflow-piev)" >&2; exit 2 ;;
    esac
    echo "[levers] $(date -u +%H:%M:%S) $name ${over[*]:-} ${extra[*]:-}"
    "$PY" -m densephys.train env=slide_collide train.seed="$seed" probe.curve=true logger.mode=offline \
      train.progress=false run_name="$name" "${over[@]}" "${extra[@]}" > "runs/logs/$lever-s$seed.log" 2>&1 \
      || echo "[levers] $name failed: see runs/logs/$lever-s$seed.log"
  done
}

main "$@"; exit $?
