#!/usr/bin/env bash
# The short-run search for a reward that is right where the policy goes: human-100 as it is,
# QPA's whole recipe (the qpa preset) and human-100 with --reward-pessimism 0.5, Hopper-v5,
# 40k steps, seeds 0-1 then 2, on the controls' commit (run it from the same frozen worktree
# as controls_grid.sh, on the other core); it resumes where it stopped:
#
#     cd /work/frozen && PYTHONPATH=$PWD/src taskset -c 1 bash ~/gapref/benchmarks/reward_search.sh OUT
#
# (the script from your checkout, the code from the worktree; gapref on PATH).
#
# OUT defaults to results; the grids are OUT/qsearch40k and OUT/qsearch40k-pessimism-0-5.
set -euo pipefail
out=${1:-results}
common=(--envs Hopper-v5 --steps 40000 --workers 1)
extra=(checkpoint_every=10000 eval_every=10000 eval_episodes=10)
for seeds in 2 3; do
  MUJOCO_GL=egl gapref reproduce --methods human-100,qpa --seeds "$seeds" \
    --out "$out/qsearch40k" "${common[@]}" --extra "${extra[@]}"
  MUJOCO_GL=egl gapref reproduce --methods human-100 --seeds "$seeds" \
    --out "$out/qsearch40k-pessimism-0-5" "${common[@]}" --extra "${extra[@]}" \
    reward_pessimism=0.5
done
