#!/usr/bin/env bash
# The controls on one commit: real-reward, then oracle-100 and human-100, on Hopper-v5,
# Walker2d-v5 and HalfCheetah-v5, seeds 0-4, 100k steps (README's results command). Run it
# from a frozen worktree of the controls' commit, so that every cell runs the same code, on
# one core; it resumes where it stopped:
#
#     git worktree add /work/frozen ada9ff2
#     cd /work/frozen && PYTHONPATH=$PWD/src taskset -c 0 bash ~/gapref/benchmarks/controls_grid.sh OUT
#     python benchmarks/keep_cells.py OUT benchmarks/results/controls100k   # finished cells
#
# (the script from your checkout, the code from the worktree; gapref on PATH).
# OUT defaults to results/controls100k (of the worktree you run it from).
set -euo pipefail
out=${1:-results/controls100k}
for methods in real-reward oracle-100,human-100; do
  MUJOCO_GL=egl gapref reproduce --envs Hopper-v5,Walker2d-v5,HalfCheetah-v5 \
    --methods "$methods" --seeds 5 --steps 100000 --workers "${WORKERS:-1}" --out "$out" \
    --extra checkpoint_every=10000 eval_every=10000 eval_episodes=10
done
