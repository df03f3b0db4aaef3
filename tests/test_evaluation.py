"""The evaluation's episodes, recorded: what benchmarks/discounted_values.py scores."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from gapref.envs import make_env
from gapref.evaluation import evaluate
from gapref.learn.agent import SAC
from gapref.learn.spec import SACConfig
from gapref.metrics import EVAL_LENGTH, EVAL_MEAN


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
