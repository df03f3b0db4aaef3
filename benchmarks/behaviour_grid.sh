#!/usr/bin/env bash
# The behaviours' grid: each named behaviour (docs/behaviours.md) taught by its ceiling
# (behaviour-reward, the learner on the behaviour's own score), by 700 clean labels
# (oracle-700) and by the simulated person's ~100 labels (human-100, the preset the
# noisy-person grid recommends), 100k steps, the preference grids' evaluations.
# Cells run seed by seed, so that every row has seed 0 before any has seed 1: a grid cut
# short still compares rows on the same seeds. Each line resumes where it stopped; run the
# script again to go on. One behaviour per core, from a frozen worktree:
#
#     git worktree add /tmp/frozen HEAD && cd /work/main   # then, per core:
#     PYTHONPATH=/tmp/frozen/src taskset -c 0 bash benchmarks/behaviour_grid.sh cheetah-run-backward &
#     PYTHONPATH=/tmp/frozen/src taskset -c 1 bash benchmarks/behaviour_grid.sh hopper-backflip &
#     gapref plot results/behaviour100k-cheetah-run-backward   # its table, with the success measure
#
# SEEDS (default 3) and STEPS (default 100000) change the grid's size.
set -euo pipefail
behaviour=${1:?give a behaviour: hopper-backflip, hopper-jump-in-place, cheetah-run-backward or walker-flip}
case "$behaviour" in
    hopper-backflip | hopper-jump-in-place) env=Hopper-v5 ;;
    cheetah-run-backward) env=HalfCheetah-v5 ;;
    walker-flip) env=Walker2d-v5 ;;
    *) echo "behaviour_grid.sh: unknown behaviour '$behaviour'; use hopper-backflip," \
        "hopper-jump-in-place, cheetah-run-backward or walker-flip" >&2; exit 2 ;;
esac
out=results/behaviour100k-$behaviour
extra=(eval_every=10000 eval_episodes=10 checkpoint_every=10000 "behaviour=$behaviour")
for seeds in $(seq 1 "${SEEDS:-3}"); do
    for method in behaviour-reward oracle-700 human-100; do
        gapref reproduce --methods "$method" --envs "$env" --seeds "$seeds" \
            --steps "${STEPS:-100000}" --workers 1 --out "$out" --extra "${extra[@]}"
    done
done
