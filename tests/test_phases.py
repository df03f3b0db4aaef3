"""The training loop's parts, alone: the end of PEBBLE's pre-training comes once and marks
itself, the env stream hands back each ended episode's true return and the state a fallen
copy reached, the learner's reward of a step, and the metrics row's throughput."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from gapref.envs import make_vec_env
from gapref.metrics import STEPS_PER_SECOND, TRUE_RETURN_MEAN, NumericalError
from gapref.phases import EnvStream, PreTraining, Throughput, Transition, learner_reward


def test_pre_training_ends_once_at_its_end_and_a_resumed_run_knows_it_ended() -> None:
    counters: dict[str, int] = {}
    pre = PreTraining(learning_starts=1000, steps=500, counters=counters)
    assert pre.intrinsic(1000) and pre.intrinsic(1499) and pre.intrinsic(1500) is False
    ended = [step for step in range(0, 3000, 6) if pre.ends(step)]
    assert ended == [1500] and counters == {"pretrained": 1}
    again = PreTraining(1000, 500, dict(counters))  # resumed from a later checkpoint
    assert not any(again.ends(step) for step in range(1500, 3000, 6))
    none = PreTraining(1000, 0, {})
    assert none.intrinsic(10) is None and not any(none.ends(s) for s in range(0, 3000, 6))


def test_the_stream_returns_each_ended_episodes_true_return_and_the_state_it_reached() -> None:
    envs = make_vec_env("InvertedPendulum-v5", 2)  # random actions topple it within ~10 steps
    stream = EnvStream(envs, envs.single_action_space)
    stream.reset(seed=3)
    rewards: list[list[float]] = [[], []]
    ended: list[float] = []
    expected: list[float] = []
    for _ in range(60):
        t = stream.step(stream.random_actions())
        for i in range(2):
            rewards[i].append(float(t.true_reward[i]))
            if t.done[i]:
                expected.append(sum(rewards[i]))
                rewards[i] = []
                # The fallen copy's real next state is its last, not the reset's first.
                assert not np.allclose(t.real_next_obs[i], t.next_obs[i])
        before = stream.episode_step.copy()
        ended += stream.advance(t)
        assert np.array_equal(stream.episode_step, np.where(t.done, 0, before + 1))
        assert stream.obs is t.next_obs
    envs.close()
    assert len(ended) >= 4 and ended == pytest.approx(expected)


def _step(true_reward: list[float], terminated: list[bool]) -> Transition:
    n = len(true_reward)
    zeros = np.zeros((n, 3), np.float32)
    done = np.asarray(terminated)
    return Transition(zeros[:, :1], zeros, zeros, np.asarray(true_reward), done, done)


def test_the_learner_gets_the_true_reward_without_a_model_and_r_hat_with_its_fall() -> None:
    t = _step([1.0, 2.0], [False, True])
    obs = np.zeros((2, 3), np.float32)
    plain: Any = SimpleNamespace(cfg=None, reward_model=None)
    reward, absorbing = learner_reward(plain, obs, t, step=0, held=-3.0)
    assert reward.tolist() == [1.0, 2.0] and absorbing.tolist() == [0.0, 0.0]

    class Constant:
        def reward(self, obs: np.ndarray, act: np.ndarray, bonus: float) -> np.ndarray:
            return np.full(len(obs), 0.5 + bonus, np.float32)

    for absorbing_states, expected in ((True, [0.0, -3.0]), (False, [0.0, 0.0])):
        cfg = SimpleNamespace(
            reward=SimpleNamespace(bonus_at=lambda step: 0.25),
            feedback=SimpleNamespace(absorbing_states=absorbing_states),
        )
        learned: Any = SimpleNamespace(cfg=cfg, reward_model=Constant())
        reward, absorbing = learner_reward(learned, obs, t, step=0, held=-3.0)
        assert reward.tolist() == [0.75, 0.75] and absorbing.tolist() == expected


def test_the_metrics_row_counts_steps_since_the_last_and_refuses_a_non_finite_figure() -> None:
    meter = Throughput(step=0, tick=0.0)
    row = meter.row(1000, [float(r) for r in range(30)], {})
    assert row[STEPS_PER_SECOND] > 0 and row[TRUE_RETURN_MEAN] == pytest.approx(19.5)
    assert meter.step == 1000
    with pytest.raises(NumericalError):
        meter.row(2000, [], {"critic_loss": np.float32("nan")})  # type: ignore[dict-item]
