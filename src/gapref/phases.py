"""The training loop's parts, each testable alone: acting in the vector env
(:class:`EnvStream`), the learner's reward of a step (:func:`learner_reward`), the end of
PEBBLE's pre-training (:class:`PreTraining`), RIME's warm start (:func:`warm_start`), an
evaluation (:func:`evaluation`) and the periodic metrics row (:class:`Throughput`).
:func:`gapref.train.train_loop` walks them in Algorithm 1's order."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import gymnasium as gym
import jax
import numpy as np

from gapref.envs import vec_sim_states
from gapref.evaluation import evaluate, reward_on_policy
from gapref.metrics import STEPS_PER_SECOND, TRUE_RETURN_MEAN, WARM_START_LOSS, check_finite

if TYPE_CHECKING:
    from gapref.build import Parts
    from gapref.metrics import MetricsLogger


@dataclass(frozen=True)
class Transition:
    """One vector step's outcome, every array ``[n_envs, ...]``; ``real_next_obs`` is the
    state each copy reached (its final observation where the episode ended), ``next_obs``
    the one it acts from next (a reset's)."""

    act: np.ndarray
    next_obs: np.ndarray
    real_next_obs: np.ndarray
    true_reward: np.ndarray
    terminated: np.ndarray
    done: np.ndarray


@dataclass
class EnvStream:
    """The vector env as the loop sees it: what each copy observes now, its MuJoCo state
    and episode counters, and the true returns of the episodes that ended (kept aside
    from the learner)."""

    envs: gym.vector.SyncVectorEnv
    act_space: gym.Space  # type: ignore[type-arg]
    obs: np.ndarray = field(init=False)
    states: np.ndarray = field(init=False)
    episode_step: np.ndarray = field(init=False)
    episode_return: np.ndarray = field(init=False)

    def reset(self, seed: int) -> None:
        n = self.envs.num_envs
        self.obs, _ = self.envs.reset(seed=seed)
        self.act_space.seed(seed)
        self.states = vec_sim_states(self.envs)
        self.episode_step = np.zeros(n, dtype=np.int64)
        self.episode_return = np.zeros(n)

    def random_actions(self) -> np.ndarray:
        """An action per copy from the action space (before --learning-starts)."""
        return np.stack([self.act_space.sample() for _ in range(self.envs.num_envs)])

    def step(self, act: np.ndarray) -> Transition:
        next_obs, true_reward, terminated, truncated, info = self.envs.step(act)
        done = terminated | truncated
        real_next_obs = next_obs.copy()
        if done.any():
            real_next_obs[done] = np.stack(info["final_obs"][done])
        return Transition(act, next_obs, real_next_obs, true_reward, terminated, done)

    def advance(self, t: Transition) -> list[float]:
        """Move on to ``t``'s next observations; the true returns of the episodes it ended."""
        self.episode_return += t.true_reward
        ended = [float(self.episode_return[i]) for i in np.flatnonzero(t.done)]
        self.episode_return[t.done] = 0.0
        self.episode_step = np.where(t.done, 0, self.episode_step + 1)
        self.obs = t.next_obs
        self.states = vec_sim_states(self.envs)
        return ended


def learner_reward(
    parts: Parts, obs: np.ndarray, t: Transition, step: int, held: float
) -> tuple[np.ndarray, np.ndarray]:
    """The reward ``[n]`` the learner stores for a step (the true one without a reward
    model, else r̂ with its bonus) and each copy's absorbing-state reward ``[n]``: ``held``
    (r̂'s absorbing state, DESIGN.md) where the copy fell, else 0. Always arrays: one
    compilation of the learner's step."""
    cfg, reward_model = parts.cfg, parts.reward_model
    absorbing = np.zeros(len(obs), np.float32)
    if reward_model is None:
        return t.true_reward.astype(np.float32), absorbing  # the true reward pays 0 after a fall
    reward = reward_model.reward(obs, t.act, cfg.reward.bonus_at(step))
    if cfg.feedback.absorbing_states:
        absorbing[t.terminated] = held
    return reward, absorbing


@dataclass
class PreTraining:
    """PEBBLE's pre-training: from --learning-starts, ``--pretrain-steps`` env steps on the
    state-entropy reward. ``counters["pretrained"]`` (checkpointed) marks it over; only
    :meth:`ends` sets it."""

    learning_starts: int
    steps: int
    counters: dict[str, int]

    @property
    def end(self) -> int:
        """The env step it ends at (0: no pre-training)."""
        return self.learning_starts + self.steps if self.steps else 0

    def intrinsic(self, step: int) -> bool | None:
        """Whether the learner's step at env step ``step`` is on the intrinsic reward; None
        in a run without pre-training."""
        return (step < self.end) if self.end else None

    def ends(self, step: int) -> bool:
        """True once: at the first vector step that reaches :attr:`end`, which it marks."""
        if not self.end or step < self.end or self.counters.get("pretrained"):
            return False
        self.counters["pretrained"] = 1
        return True


def warm_start(parts: Parts, logger: MetricsLogger, step: int) -> None:
    """RIME's warm start, as pre-training ends and before the first fit: r̂ regresses onto
    the intrinsic reward of every stored transition, so the critics that learned its value
    can stay."""
    assert parts.reward_model is not None
    loss = parts.reward_model.warm_start(*parts.buffer.transitions(), parts.rng)
    logger.log(step, {WARM_START_LOSS: loss})


def evaluation(parts: Parts, step: int) -> dict[str, float]:
    """The deterministic policy's episodes on the true reward and, once r̂ is fitted, how r̂
    judges where the policy went since the last evaluation."""
    cfg, feedback, reward_model = parts.cfg, parts.feedback, parts.reward_model
    episodes: list[dict[str, np.ndarray]] = []
    ev = evaluate(parts.sac, parts.eval_env, cfg.eval_episodes, 10_000 + step, None, episodes)
    if feedback is not None and reward_model is not None and reward_model.fitted:
        h = feedback.segment_length
        window = max(cfg.eval_every // cfg.num_envs, 4 * h)
        ev |= reward_on_policy(reward_model, parts.buffer, window, h, step, episodes)
    return ev


@dataclass
class Throughput:
    """The periodic metrics row: env steps per second since the last row, the mean true
    return of the latest episodes, and the learner's own figures."""

    step: int
    tick: float = field(default_factory=time.monotonic)

    def row(
        self, step: int, recent_returns: list[float], sac_metrics: dict[str, jax.Array]
    ) -> dict[str, float | int | bool]:
        now = time.monotonic()
        sps = (step - self.step) / max(now - self.tick, 1e-9)
        self.tick, self.step = now, step
        row: dict[str, float | int | bool] = {STEPS_PER_SECOND: sps}
        if recent_returns:
            row[TRUE_RETURN_MEAN] = float(np.mean(recent_returns[-20:]))
        row |= {f"sac/{k}": float(v) for k, v in sac_metrics.items()}
        check_finite(row, step)
        return row
