#!/usr/bin/env bash
# The learner's stability at 60k steps on Hopper-v5 (real reward, seeds 0-1, a deterministic
# evaluation of 5 episodes every 2k steps): CrossQ's defaults against the candidate fixes.
# Each variant is a resumable grid under results/stability60k/<variant>; the table is
# benchmarks/stability_table.py's.
#   bash benchmarks/stability_search.sh [variant ...]
set -euo pipefail
cd "$(dirname "$0")/.."
declare -A EXTRA=(
  [crossq]="renorm_warmup=100000"  # SBX's warm-up, gapref's default before this search
  [actor-lr-3e-4]="lr=0.0003 critic_lr=0.001"
  [renorm-warmup-10k]="renorm_warmup=10000"
)
for variant in "${@:-crossq actor-lr-3e-4 renorm-warmup-10k}"; do
  for v in $variant; do
    # shellcheck disable=SC2086
    MUJOCO_GL=egl .venv/bin/gapref reproduce --envs Hopper-v5 --methods real-reward --seeds 2 \
      --steps 60000 --workers 2 --out "results/stability60k/$v" \
      --extra eval_every=2000 eval_episodes=5 checkpoint_every=20000 ${EXTRA[$v]}
  done
done
