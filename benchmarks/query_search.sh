#!/usr/bin/env bash
# The short-run search for a reward that is right where the policy goes: REED's
# dynamics-aware reward (the reed preset), then human-100 with --policy-vs-best 1.0 (every
# query after the first fit sets the newest policy's segment against what r̂ ranks best), and
# a schedule that asks later (25 labels first, then 15 a round, the same budget of 100) with
# and without it. Hopper-v5, 40k steps, seed 0 of each, then seed 1, then seed 2. Run it from
# a frozen worktree of a commit that has both flags; it resumes where it stopped:
#
#     git worktree add /work/frozen-q 0c3027d
#     cd /work/frozen-q && PYTHONPATH=$PWD/src taskset -c 1 bash ~/gapref/benchmarks/query_search.sh OUT
#
# (the script from your checkout, the code from the worktree; gapref on PATH).
# OUT defaults to results; the grids are OUT/qsearch40k-baseline (reed, and human-100's seed
# 0) and OUT/qsearch40k-<candidate>. Their human-100 baseline is reward_search.sh's
# (OUT/qsearch40k, the controls' commit ada9ff2): human-100's seed 0 on 0c3027d repeated every
# one of its 529 logged numbers bit for bit, so the two commits train it alike and
# `gapref plot --allow-mixed-versions` may set them side by side, saying so.
set -euo pipefail
out=${1:-results}
common=(--envs Hopper-v5 --steps 40000 --workers 1)
extra=(checkpoint_every=10000 eval_every=10000 eval_episodes=10)
later=(labels_initial=25 labels_per_round=15)
for seeds in 1 2 3; do
  MUJOCO_GL=egl gapref reproduce --methods reed --seeds "$seeds" \
    --out "$out/qsearch40k-baseline" "${common[@]}" --extra "${extra[@]}"
  MUJOCO_GL=egl gapref reproduce --methods human-100 --seeds "$seeds" \
    --out "$out/qsearch40k-policy-vs-best-1-0" "${common[@]}" --extra "${extra[@]}" \
    policy_vs_best=1.0
  MUJOCO_GL=egl gapref reproduce --methods human-100 --seeds "$seeds" \
    --out "$out/qsearch40k-later" "${common[@]}" --extra "${extra[@]}" "${later[@]}"
  MUJOCO_GL=egl gapref reproduce --methods human-100 --seeds "$seeds" \
    --out "$out/qsearch40k-later-policy-vs-best-1-0" "${common[@]}" --extra "${extra[@]}" \
    "${later[@]}" policy_vs_best=1.0
done
