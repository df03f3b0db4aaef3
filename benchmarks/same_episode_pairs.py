"""Pairs from two episodes or from one: which teaches an r̂ that prefers reaching the goal?

For each seed: ``--episodes`` episodes of uniformly random actions scaled by
``--action-scale`` (1: the warm-up's flailing; 0.1: a policy that has learned to barely move);
175 pairs labeled by the oracle, cut three ways: whole episodes, two half-episodes of two
episodes, and the two halves of one episode (``--same-episode-pairs``); one reward fit each.
Each r̂ then compares 30 episodes of the ``--reference`` run's policy with 30 of zero actions
from the same starts: the share where it prefers the policy (the true reward's share is
printed beside), and it orders 100 fresh whole-episode pairs.

    python benchmarks/same_episode_pairs.py \\
        --reference results/clean20k/Reacher-v5/real-reward/s0 [--action-scale 0.1] \\
        [--seeds 3] [--labels 175] [--name same_episode_pairs_Reacher-v5]
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]
from learned_reward_probe import episodes  # type: ignore[import-not-found]
from reward_inputs import labeled  # type: ignore[import-not-found]

from gapref import checkpoint
from gapref.build import load_policy
from gapref.preference.reward_model import RewardModel
from gapref.rundir import RunDir
from gapref.types import Pair, Segment

Episode = tuple[np.ndarray, np.ndarray, np.ndarray]


def rollouts(env_id: str, act, n: int, seed: int) -> list[Episode]:  # type: ignore[no-untyped-def]
    """Episodes with their per-step true rewards (``episodes`` keeps only the return)."""
    from gapref.envs import make_env

    env = make_env(env_id)
    out = []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        seen, acts, rewards, done = [], [], [], False
        while not done:
            a = act(obs)
            seen.append(obs)
            acts.append(a)
            obs, reward, terminated, truncated, _ = env.step(a)
            rewards.append(reward)
            done = terminated or truncated
        out.append(
            (np.array(seen, np.float32), np.array(acts, np.float32), np.array(rewards, np.float32))
        )
    env.close()
    return out


def segment(episode: Episode, cut: slice = slice(None)) -> Segment:
    obs, act, reward = (x[cut] for x in episode)
    return Segment(obs=obs, act=act, true_reward=reward, sim_state=np.zeros((len(reward), 1)))


def main() -> None:
    warnings.filterwarnings("ignore")
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reference", type=Path, required=True)
    parser.add_argument("--action-scale", type=float, default=0.1)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--labels", type=int, default=175)
    parser.add_argument("--name", default=None)
    args = parser.parse_args()
    if args.seeds < 1 or args.labels < 1:
        parser.error("--seeds and --labels must be integers >= 1")
    env_id = str(RunDir(args.reference).read_config()["env"])
    policy = load_policy(args.reference)
    act_dim = len(checkpoint.read(RunDir(args.reference).checkpoint("final"))["act_low"])
    good = episodes(env_id, lambda o: policy.act(o[None], deterministic=True)[0], 30, 100)
    still = episodes(env_id, lambda o: np.zeros(act_dim, np.float32), 30, 100)
    true_share = float(np.mean([g[2] > s[2] for g, s in zip(good, still, strict=True)]))
    results: dict[str, object] = {"env": env_id, "action_scale": args.action_scale, "seeds": {}}
    print(
        f"{env_id}, action scale {args.action_scale}: the true reward prefers the policy in "
        f"{true_share:.2f}"
    )
    n = args.labels
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        scale = args.action_scale
        eps = rollouts(
            env_id,
            lambda o, rng=rng, scale=scale: (scale * rng.uniform(-1, 1, act_dim)).astype(
                np.float32
            ),
            2 * n + 200,
            seed * 10_000,
        )
        half = len(eps[0][2]) // 2
        first, second = slice(0, half), slice(half, 2 * half)
        ways: dict[str, list[Pair]] = {
            "whole episodes": [(segment(eps[2 * i]), segment(eps[2 * i + 1])) for i in range(n)],
            "halves of two episodes": [
                (segment(eps[2 * i], first), segment(eps[2 * i + 1], second)) for i in range(n)
            ],
            "halves of one episode": [
                (segment(eps[i], first), segment(eps[i], second)) for i in range(n)
            ],
        }
        fresh = [(segment(eps[2 * n + 2 * i]), segment(eps[2 * n + 2 * i + 1])) for i in range(100)]
        row = {}
        for name, pairs in ways.items():
            model = RewardModel(good[0][0].shape[1], act_dim, seed=seed + 1)
            model.fit(labeled(pairs, rng), np.random.default_rng(seed))
            prefers = float(
                np.mean(
                    [
                        model.reward(g[0], g[1]).sum() > model.reward(s[0], s[1]).sum()
                        for g, s in zip(good, still, strict=True)
                    ]
                )
            )
            row[name] = {"prefers_policy": prefers, "fresh_accuracy": model.oracle_accuracy(fresh)}
            print(
                f"  seed {seed}, {name:22s}: prefers the policy {prefers:.2f}, fresh pairs "
                f"{row[name]['fresh_accuracy']:.2f}",
                flush=True,
            )
        results["seeds"][str(seed)] = row  # type: ignore[index]
    results["true_prefers_policy"] = true_share
    name = args.name or f"same_episode_pairs_{env_id}_scale{args.action_scale:g}"
    print(f"written: {save(name, results)}")


if __name__ == "__main__":
    main()
