#!/usr/bin/env bash
# REED's dynamics-aware reward (the reed preset) against human-100 at the protocol's 100k steps
# on Hopper-v5, seed by seed (reed then human-100 on seed 0, then seed 1, ...), with the
# controls' evaluation settings, so that the short runs' leader is judged where the short runs
# cannot judge it (docs/experiments/learned-rewards.md, "Can 40k steps on one seed rank these
# methods?"). Run it from a frozen worktree of a commit that has the preset; it resumes where
# it stopped:
#
#     git worktree add /work/frozen-q 0c3027d
#     cd /work/frozen-q && PYTHONPATH=$PWD/src taskset -c 1 bash ~/gapref/benchmarks/reed_grid.sh OUT
#
# OUT defaults to results/reed100k. human-100 on 0c3027d repeats the controls' commit ada9ff2
# bit for bit (docs/experiments/learned-rewards.md), so its cells stand beside the controls'.
set -euo pipefail
out=${1:-results/reed100k}
for seeds in 1 2 3 4 5; do
  MUJOCO_GL=egl gapref reproduce --envs Hopper-v5 --methods reed,human-100 --seeds "$seeds" \
    --steps 100000 --workers 1 --out "$out" \
    --extra checkpoint_every=10000 eval_every=10000 eval_episodes=10
done
