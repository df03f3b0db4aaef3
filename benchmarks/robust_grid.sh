#!/usr/bin/env bash
# The 100k grid for learning from a noisy person, one env: oracle-100 (the control: the same
# schedule answered without mistakes), human-100 as it is, human-100 and gan-50 with the
# robust learning the 50k search chose, and human-100 with it at 250 person labels; 3 seeds,
# the committed grid's evaluations. Each line resumes where it stopped; run it again to go on.
# One env per core, from a frozen worktree so that every cell runs the same code:
#
#     git worktree add /tmp/frozen HEAD && cd /work/main   # then, per core:
#     PYTHONPATH=/tmp/frozen/src taskset -c 0 bash benchmarks/robust_grid.sh Hopper-v5 &
#     PYTHONPATH=/tmp/frozen/src taskset -c 1 bash benchmarks/robust_grid.sh HalfCheetah-v5 &
#     gapref plot results/robust100k     # and results/robust100k-<name> for each variant
#
# ROBUST (default: reward_denoise=rime) is the --extra the search chose, e.g.
#     ROBUST="reward_label_noise=0.1" bash benchmarks/robust_grid.sh Walker2d-v5
set -euo pipefail
env=${1:?give an env id, e.g. Hopper-v5}
robust=${ROBUST:-reward_denoise=rime}
name=${robust//[^a-z0-9]/-}
common=(--envs "$env" --seeds 3 --steps 100000 --workers 1)
extra=(eval_every=10000 eval_episodes=10 checkpoint_every=10000)
gapref reproduce --methods oracle-100,human-100 --out results/robust100k "${common[@]}" \
    --extra "${extra[@]}"
gapref reproduce --methods human-100,gan-50 --out "results/robust100k-$name" "${common[@]}" \
    --extra "${extra[@]}" $robust
gapref reproduce --methods human-100 --out "results/robust100k-$name-250" "${common[@]}" \
    --extra "${extra[@]}" $robust label_budget=250 labels_initial=100 labels_per_round=17
