"""The deterministic policy's return on the true reward: what every learning curve shows."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from gapref.envs import sim_state
from gapref.learn.agent import SAC
from gapref.metrics import EVAL_LENGTH, EVAL_MEAN, EVAL_STD


def evaluate(
    sac: SAC,
    env: gym.Env,
    episodes: int,
    seed: int,
    record: list[np.ndarray] | None = None,
    trajectories: list[dict[str, np.ndarray]] | None = None,
) -> dict[str, float]:
    """True-reward return of the deterministic policy over ``episodes`` episodes.

    ``record`` receives the MuJoCo state before every step of the first episode (for a video);
    ``trajectories`` one dict per episode: ``obs`` ``[T, O]`` and ``act`` ``[T, A]`` (each
    step's), ``reward`` ``[T]`` (the true reward) and ``fell`` (whether it ended terminated).
    """
    returns, lengths = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, length, done, terminated = 0.0, 0, False, False
        steps: list[tuple[np.ndarray, np.ndarray, float]] = []
        while not done:
            if record is not None and i == 0:
                record.append(sim_state(env))
            act = sac.act(obs[None], deterministic=True)[0]
            next_obs, reward, terminated, truncated, _ = env.step(act)
            if trajectories is not None:
                steps.append((obs, act, float(reward)))
            obs = next_obs
            total += float(reward)
            length += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(length)
        if trajectories is not None:
            observations, actions, rewards = zip(*steps, strict=True)
            trajectories.append(
                {
                    "obs": np.asarray(observations, np.float32),
                    "act": np.asarray(actions, np.float32),
                    "reward": np.asarray(rewards),
                    "fell": np.asarray(bool(terminated)),
                }
            )
    return {
        EVAL_MEAN: float(np.mean(returns)),
        EVAL_STD: float(np.std(returns)),
        EVAL_LENGTH: float(np.mean(lengths)),
    }
