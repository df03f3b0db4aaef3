#!/usr/bin/env bash
# The method search for learning from a noisy person, one env: human-100 as it is, with RIME's
# label selection, its oracle-answered control (oracle-100), and with the noise-aware
# likelihood, at 50k steps, 3 seeds (50k ranks the methods as 100k does:
# benchmarks/short_run_ranking.py). Each line resumes where it stopped; run it again to go on.
# One env per core, from a frozen worktree so that every cell runs the same code:
#
#     taskset -c 0 bash benchmarks/robust_search.sh Hopper-v5 &
#     taskset -c 1 bash benchmarks/robust_search.sh HalfCheetah-v5 &
#     python benchmarks/robust_search_table.py human-100=results/search50k \
#         rime=results/search50k-rime oracle-100=results/search50k:oracle-100 \
#         noise=results/search50k-noise
set -euo pipefail
env=${1:?give an env id, e.g. Hopper-v5}
common=(--envs "$env" --seeds 3 --steps 50000 --workers 1)
extra=(eval_every=10000 eval_episodes=10 checkpoint_every=10000)
gapref reproduce --methods human-100 --out results/search50k "${common[@]}" --extra "${extra[@]}"
gapref reproduce --methods human-100 --out results/search50k-rime "${common[@]}" \
    --extra "${extra[@]}" reward_denoise=rime
gapref reproduce --methods oracle-100 --out results/search50k "${common[@]}" --extra "${extra[@]}"
gapref reproduce --methods human-100 --out results/search50k-noise "${common[@]}" \
    --extra "${extra[@]}" reward_label_noise=0.1
