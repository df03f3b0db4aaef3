"""SAC training throughput: gapref's trainer against Stable-Baselines3's SAC, same command.

Both train on Hopper-v5's true reward with the same networks (actor and critics 2x64, then
2x256), batch 256 and one gradient step per env step, on one env copy and one torch thread.
Throughput is env steps per second after the random-action warm-up, so it counts acting,
storing, sampling and the SAC update. The last line is ``speedup_vs_sb3=<ratio at 2x64>``.

    python benchmarks/sac_throughput.py [--steps 3000] [--warmup 1000]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import torch
from _common import save  # type: ignore[import-not-found]


def gapref_steps_per_second(hidden: int, steps: int, warmup: int, seed: int) -> float:
    from gapref.config import TrainConfig
    from gapref.train import run

    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(
            env="Hopper-v5",
            method="real-reward",
            steps=warmup + steps,
            seed=seed,
            out=Path(tmp) / "run",
            actor_hidden=(hidden, hidden),
            critic_hidden=(hidden, hidden),
            num_envs=1,
            learning_starts=warmup,
            batch_size=256,
            eval_every=10**9,
            eval_episodes=1,
            log_every=500,
            progress=False,
            torch_threads=1,
        )
        run(cfg)
        rows = [json.loads(line) for line in (cfg.out / "metrics.jsonl").open()]  # type: ignore[operator]
    # Rows log the rate since the previous row; keep those wholly after the warm-up.
    rates = [
        r["rollout/steps_per_second"]
        for r in rows
        if "rollout/steps_per_second" in r and r["step"] > warmup + 500
    ]
    return sum(rates) / len(rates)


def sb3_steps_per_second(hidden: int, steps: int, warmup: int, seed: int) -> float:
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    model = SAC(
        "MlpPolicy",
        gym.make("Hopper-v5"),
        policy_kwargs={"net_arch": [hidden, hidden]},
        batch_size=256,
        learning_starts=warmup,
        train_freq=1,
        gradient_steps=1,
        seed=seed,
        device="cpu",
        verbose=0,
    )
    model.learn(warmup + 500)  # warm-up plus a few updates, untimed
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed env steps per run")
    parser.add_argument("--warmup", type=int, default=1000, help="random-action steps first")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    results: dict[str, dict[str, float]] = {}
    for hidden in (64, 256):
        sb3 = sb3_steps_per_second(hidden, args.steps, args.warmup, args.seed)
        ours = gapref_steps_per_second(hidden, args.steps, args.warmup, args.seed)
        results[f"{hidden}x{hidden}"] = {
            "gapref_steps_per_s": ours,
            "sb3_steps_per_s": sb3,
            "speedup": ours / sb3,
        }
        print(
            f"2x{hidden}: gapref {ours:7.1f} steps/s   sb3 {sb3:7.1f} steps/s   "
            f"speedup {ours / sb3:.2f}",
            flush=True,
        )
    path = save("sac_throughput", {"args": vars(args), "results": results})
    print(f"results: {path}")
    print(f"speedup_vs_sb3={results['64x64']['speedup']:.2f}")


if __name__ == "__main__":
    main()
