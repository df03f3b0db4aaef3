"""The evaluation's episodes, recorded (what benchmarks/discounted_values.py scores), and the
reward model judged on the newest policy's own segments."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from gapref.data.replay import ReplayBuffer
from gapref.envs import make_env
from gapref.evaluation import evaluate, reward_on_policy
from gapref.metrics import (
    EVAL_LEARNED_MEAN,
    EVAL_LENGTH,
    EVAL_MEAN,
    POLICY_ACCURACY,
    POLICY_RANK_CORR,
)
from gapref.rl.agent import SAC
from gapref.rl.spec import SACConfig


def test_recorded_episodes_are_the_ones_the_evaluation_scored() -> None:
    env = make_env("InvertedPendulum-v5")
    low, high = env.action_space.low, env.action_space.high
    obs_dim = env.observation_space.shape[0]
    sac = SAC(
        obs_dim, low, high, SACConfig(actor_hidden=(8,), critic_hidden=(8,)), jax.random.key(0)
    )
    episodes: list[dict[str, np.ndarray]] = []
    metrics = evaluate(sac, env, 3, seed=7, trajectories=episodes)
    assert len(episodes) == 3
    returns = [float(e["reward"].sum()) for e in episodes]
    assert metrics[EVAL_MEAN] == pytest.approx(np.mean(returns))
    assert metrics[EVAL_LENGTH] == pytest.approx(np.mean([len(e["reward"]) for e in episodes]))
    for e in episodes:
        steps = len(e["reward"])
        assert e["obs"].shape == (steps, obs_dim) and e["act"].shape == (steps, 1)
        assert np.all(e["act"] >= low) and np.all(e["act"] <= high)
        # An untrained pendulum falls long before the 1000-step limit: a termination.
        assert bool(e["fell"]) and steps < 1000
    first, _ = env.reset(seed=7)
    assert np.array_equal(episodes[0]["obs"][0], first.astype(np.float32))  # the same seeds
    # Without the list, the same scores: recording changes nothing.
    assert evaluate(sac, env, 3, seed=7) == metrics


class _ReadsFirstFeature:
    """A stand-in reward model whose r̂ of a step is its observation's first feature."""

    def segment_returns(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        return obs[..., 0].sum(-1)[None]  # one member

    def reward(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        return obs[:, 0]


def _buffer_where_r_hat_is_right_only_lately(steps: int, recent: int) -> ReplayBuffer:
    """One env; the true reward is +obs[0] in the last ``recent`` steps and -obs[0] before:
    r̂ = obs[0] is right where the policy goes now and wrong where it went."""
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(steps, 1, 2, 1, 2)
    for t in range(steps):
        obs = rng.normal(size=(1, 2)).astype(np.float32)
        sign = 1.0 if t >= steps - recent else -1.0
        episode_step = np.array([t % 200])
        buffer.add(
            obs, np.zeros((1, 1)), sign * obs[:, 0], np.zeros(1, bool), obs, obs, episode_step
        )
    return buffer


def test_the_reward_is_judged_where_the_policy_goes_now() -> None:
    buffer = _buffer_where_r_hat_is_right_only_lately(4000, recent=1000)
    model = _ReadsFirstFeature()
    now = reward_on_policy(model, buffer, 1000, 20, step=4000)  # type: ignore[arg-type]
    assert now[POLICY_ACCURACY] == 1.0 and now[POLICY_RANK_CORR] == pytest.approx(1.0)
    # Over the whole buffer the same model is right on a quarter of the experience only.
    whole = reward_on_policy(model, buffer, 4000, 20, step=4000)  # type: ignore[arg-type]
    assert whole[POLICY_ACCURACY] < 0.6 and whole[POLICY_RANK_CORR] < 0.0
    # The same step draws the same pairs: a resumed run measures what the first one did.
    assert reward_on_policy(model, buffer, 1000, 20, step=4000) == now  # type: ignore[arg-type]
    episodes = [{"obs": np.ones((5, 2), np.float32), "act": np.zeros((5, 1), np.float32)}]
    with_episodes = reward_on_policy(model, buffer, 1000, 20, 4000, episodes)  # type: ignore[arg-type]
    assert with_episodes[EVAL_LEARNED_MEAN] == pytest.approx(5.0)
