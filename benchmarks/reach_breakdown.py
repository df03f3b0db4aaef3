"""Where a Reacher-v5 policy's return goes: reaching, holding the target, and effort.

Reacher's reward per step is minus the fingertip's distance to the target minus 0.1 x the
squared action. Two policies with the same return can differ in how fast they reach, how close
they hold the fingertip afterwards, or how hard they push. This evaluates each run's saved
final policy (deterministic, the same starts for every run) and splits its return:

    python benchmarks/reach_breakdown.py results/reacher40k/Reacher-v5/real-reward/s0 \\
        results/reacher40k-same/Reacher-v5/synthetic-175/s0 [--episodes 50] [--name NAME]

Per run: the return, the summed distance over the first 15 steps (reaching) and the other 35
(holding), the summed effort, and the mean distance over the last 10 steps (metres).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.build import load_policy

REACH = 15  # steps counted as reaching; the rest hold the target
SEED = 10_000  # the trainer's first evaluation's env seed


def breakdown(run: Path, episodes: int) -> dict[str, float]:
    """The mean over ``episodes`` of each part of the return of ``run``'s final policy."""
    sac = load_policy(run)
    env = gym.make("Reacher-v5")
    parts: dict[str, list[float]] = {"return": [], "reach": [], "hold": [], "effort": [], "end": []}
    for episode in range(episodes):
        obs, _ = env.reset(seed=SEED + episode)
        dist, effort, total, done = [], 0.0, 0.0, False
        while not done:
            action = sac.act(obs[None].astype(np.float32), deterministic=True)[0]
            obs, reward, terminated, truncated, info = env.step(action)
            dist.append(-float(info["reward_dist"]))
            effort += -float(info["reward_ctrl"])
            total += float(reward)
            done = terminated or truncated
        parts["return"].append(total)
        parts["reach"].append(sum(dist[:REACH]))
        parts["hold"].append(sum(dist[REACH:]))
        parts["effort"].append(effort)
        parts["end"].append(float(np.mean(dist[-10:])))
    return {key: round(float(np.mean(values)), 3) for key, values in parts.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="Reacher-v5 run folders")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per run")
    parser.add_argument("--name", default="reach_breakdown", help="results file name")
    args = parser.parse_args()
    results = {}
    print("| run | return | distance, steps 0-15 | steps 15-50 | effort | end distance (m) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for run in args.runs:
        if not (run / "checkpoints" / "final.ckpt").is_file():
            raise SystemExit(f"{run} has no final policy (checkpoints/final.ckpt); is it done?")
        row = results[str(run)] = breakdown(run, args.episodes)
        print(
            f"| {run} | {row['return']:.2f} | {row['reach']:.2f} | {row['hold']:.2f} | "
            f"{row['effort']:.2f} | {row['end']:.3f} |"
        )
    print(f"\nwritten: {save(args.name, results)}")


if __name__ == "__main__":
    main()
