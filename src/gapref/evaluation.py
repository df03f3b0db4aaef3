"""The deterministic policy's return on the true reward (the env's, or a behaviour's score):
what every learning curve shows; and how the reward model judges where the policy goes."""

from __future__ import annotations

from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from scipy import stats

from gapref.envs import sim_state
from gapref.metrics import (
    EVAL_ENV_MEAN,
    EVAL_LEARNED_MEAN,
    EVAL_LENGTH,
    EVAL_MEAN,
    EVAL_MEASURE,
    EVAL_STD,
    POLICY_ACCURACY,
    POLICY_DISTANCE,
    POLICY_RANK_CORR,
    POLICY_SECONDS,
)
from gapref.presets import ENV_PRESETS
from gapref.rl.agent import SAC
from gapref.types import oracle_agreement

if TYPE_CHECKING:
    from gapref.data.replay import ReplayBuffer
    from gapref.preference.reward_model import RewardModel


def distance_travelled(env_id: str, env: gym.Env, states: np.ndarray) -> dict[str, float]:
    """How far forward one recorded episode went (``states``: :func:`gapref.envs.sim_state`
    before every step) and in how many simulated seconds, on an env whose task is to move
    forward (:attr:`gapref.presets.EnvPreset.forward`); {} on any other."""
    preset = ENV_PRESETS.get(env_id)
    if preset is None or not preset.forward or len(states) < 2:
        return {}
    seconds = len(states) * float(env.unwrapped.dt)  # type: ignore[attr-defined]
    return {POLICY_DISTANCE: float(states[-1, 0] - states[0, 0]), POLICY_SECONDS: seconds}


ON_POLICY_PAIRS = 200
"""Pairs of the newest policy's own segments that :func:`reward_on_policy` judges."""
ON_POLICY_SEED = 4_242
"""Its draws have their own generator: measuring never moves the run's."""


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


def reward_on_policy(
    reward_model: RewardModel,
    buffer: ReplayBuffer,
    window: int,
    length: int,
    step: int,
    trajectories: list[dict[str, np.ndarray]] | None = None,
) -> dict[str, float]:
    """The reward model against the truth where the policy goes now (evaluation only: the
    learner never sees the true reward).

    From the newest ``window`` vector steps of ``buffer`` (the policy's own exploring
    rollouts since the last evaluation), ``ON_POLICY_PAIRS`` random pairs of ``length``-step
    segments: the share r̂ orders as their true returns do (ties left out), and the Spearman
    rank correlation of r̂'s and the true segment returns over all those segments (NaN where
    either is constant). With the evaluation's ``trajectories``, also the mean r̂ return of
    the deterministic policy's episodes (the learner's normalised reward), to set beside its
    true return over training.
    """
    rng = np.random.default_rng([ON_POLICY_SEED, step])
    segments = buffer.sample_segments(2 * ON_POLICY_PAIRS, length, rng, window)
    learned = reward_model.segment_returns(
        np.stack([s.obs for s in segments]), np.stack([s.act for s in segments])
    ).mean(0)
    true = np.array([s.true_return for s in segments])
    pairs = list(zip(segments[:ON_POLICY_PAIRS], segments[ON_POLICY_PAIRS:], strict=True))
    first_wins = learned[:ON_POLICY_PAIRS] > learned[ON_POLICY_PAIRS:]
    constant = np.ptp(true) == 0 or np.ptp(learned) == 0
    result = {
        POLICY_ACCURACY: oracle_agreement(pairs, first_wins),
        POLICY_RANK_CORR: float("nan") if constant else float(stats.spearmanr(learned, true)[0]),
    }
    if trajectories:
        result[EVAL_LEARNED_MEAN] = float(
            np.mean([reward_model.reward(t["obs"], t["act"]).sum() for t in trajectories])
        )
    return result
