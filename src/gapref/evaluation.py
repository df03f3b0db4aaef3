"""The deterministic policy's return on the true reward (the env's, or a behaviour's score):
what every learning curve shows."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from gapref.envs import sim_state
from gapref.learn.agent import SAC
from gapref.metrics import EVAL_ENV_MEAN, EVAL_LENGTH, EVAL_MEAN, EVAL_MEASURE, EVAL_STD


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
    With a behaviour's wrapper (:mod:`gapref.behaviours`) the result also holds the env's own
    return and the behaviour's success measure, each a mean over the episodes.
    """
    returns, lengths, env_returns, measures = [], [], [], []
    scored = False  # a behaviour's wrapper puts the env's own reward into every step's info
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, length, done, terminated = 0.0, 0, False, False
        env_total, measure = 0.0, 0.0
        steps: list[tuple[np.ndarray, np.ndarray, float]] = []
        while not done:
            if record is not None and i == 0:
                record.append(sim_state(env))
            act = sac.act(obs[None], deterministic=True)[0]
            next_obs, reward, terminated, truncated, info = env.step(act)
            if "env_reward" in info:
                scored = True
                env_total += float(info["env_reward"])
                measure += float(info["behaviour_progress"])
            if trajectories is not None:
                steps.append((obs, act, float(reward)))
            obs = next_obs
            total += float(reward)
            length += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(length)
        env_returns.append(env_total)
        measures.append(measure)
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
    result = {
        EVAL_MEAN: float(np.mean(returns)),
        EVAL_STD: float(np.std(returns)),
        EVAL_LENGTH: float(np.mean(lengths)),
    }
    if scored:
        result[EVAL_ENV_MEAN] = float(np.mean(env_returns))
        result[EVAL_MEASURE] = float(np.mean(measures))
    return result
