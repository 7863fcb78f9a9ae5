#!/bin/bash
# Before / after the speed issue on one machine: the code of a commit (default 3629946, the commit
# that recorded the ~50 min main job of 2026-12-16) against the working tree's, at the old cpu
# default (batch 16, warp memory, no observed flow). Run it alone:
#   bash scripts/speed_ab/run.sh [COMMIT] [ROUNDS]     (AB_ITERS=15 timed steps a round; AB_COLLECT=0 skips collection)
# Prints one line per timed training step set and per collection (500 + 100 sequences, 2 workers).
set -euo pipefail
here=$(cd "$(dirname "$0")/../.." && pwd)
commit=${1:-3629946}; rounds=${2:-3}
py="$here/.venv/bin/python"
tmp=$(mktemp -d); trap 'git -C "$here" worktree remove --force "$tmp/old" >/dev/null 2>&1 || true; rm -rf "$tmp"' EXIT
git -C "$here" worktree add -f -q "$tmp/old" "$commit"
# each version as an importable tree: src/densephys plus its envs, policies and conf packages
for v in old:"$tmp/old" new:"$here"; do
  n=${v%%:*}; r=${v#*:}; d="$tmp/$n/densephys"; mkdir -p "$d"
  for f in "$r"/src/densephys/*; do ln -s "$f" "$d/"; done
  ln -s "$r/envs" "$d/envs"; ln -s "$r/policies" "$d/policies"; ln -s "$r/conf" "$d/conf"
done
cd "$tmp"
for r in $(seq 1 "$rounds"); do
  AB_ITERS=${AB_ITERS:-15} "$py" "$here/scripts/speed_ab/train_step.py" "$tmp/old" "code of $commit, old default (round $r)" train.batch_size=16 2>&1 | tail -1
  AB_ITERS=${AB_ITERS:-15} "$py" "$here/scripts/speed_ab/train_step.py" "$tmp/new" "today's code, old default (round $r)" \
    train.batch_size=16 model.memory=warp model.observed_flow=false 2>&1 | tail -1
done
for n in $([ "${AB_COLLECT:-1}" = 1 ] && echo old new); do
  t0=$(date +%s.%N)
  "$py" "$here/scripts/speed_ab/run_module.py" "$tmp/$n" densephys.collect env=slide_collide data_dir="$tmp/data_$n" \
    scale.train_sequences=500 scale.test_sequences=100 > "$tmp/collect_$n.log" 2>&1
  echo "collection, $n code: 500 + 100 sequences, 2 workers: $(echo "$(date +%s.%N) - $t0" | bc) s"
  rm -rf "$tmp/data_$n"
done
