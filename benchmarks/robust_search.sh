#!/usr/bin/env bash
# The method search for learning from a noisy person: human-100 as it is, with RIME's label
# selection, with the noise-aware likelihood, and its oracle-answered control (oracle-100), on
# Hopper-v5 and HalfCheetah-v5 at 50k steps, 3 seeds (50k ranks the methods as 100k does:
# benchmarks/short_run_ranking.py). Each line resumes where it stopped; run it again to go on.
#
#     bash benchmarks/robust_search.sh [WORKERS]     # then: gapref plot results/search50k...
set -euo pipefail
workers=${1:-1}
common=(--seeds 3 --steps 50000 --workers "$workers")
extra=(eval_every=10000 eval_episodes=10 checkpoint_every=10000)
for env in Hopper-v5 HalfCheetah-v5; do
    gapref reproduce --envs "$env" --methods human-100 --out results/search50k "${common[@]}" \
        --extra "${extra[@]}"
    gapref reproduce --envs "$env" --methods human-100 --out results/search50k-rime "${common[@]}" \
        --extra "${extra[@]}" reward_denoise=rime
done
gapref reproduce --envs Hopper-v5,HalfCheetah-v5 --methods oracle-100 --out results/search50k \
    "${common[@]}" --extra "${extra[@]}"
gapref reproduce --envs Hopper-v5,HalfCheetah-v5 --methods human-100 \
    --out results/search50k-noise "${common[@]}" --extra "${extra[@]}" reward_label_noise=0.1
