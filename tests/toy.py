"""A toy preference problem shared by the tests: the true reward is linear in the state."""

from __future__ import annotations

import numpy as np

from gapref.data.replay import ReplayBuffer
from gapref.teachers import OracleTeacher
from gapref.types import LabeledPairs, Segment


def toy_segment(
    rng: np.random.Generator, weights: np.ndarray, h: int = 10, act_bonus: float = 0.0
) -> Segment:
    """H steps of a 3-d state and 1-d action; reward = state . weights + act_bonus * a^2."""
    obs = rng.normal(size=(h, 3)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(h, 1)).astype(np.float32)
    reward = obs @ weights + act_bonus * act[:, 0] ** 2
    return Segment(
        obs=obs, act=act, true_reward=reward.astype(np.float32), sim_state=np.zeros((h, 1))
    )


def labeled(
    pairs: list[tuple[Segment, Segment]], rng: np.random.Generator, source: str = "oracle"
) -> LabeledPairs:
    """The pairs answered by a deterministic oracle, as training data."""
    return LabeledPairs.from_labels(pairs, OracleTeacher(source=source).label(pairs, rng))


def toy_reacher_buffer(rng: np.random.Generator, episodes: int, h: int = 20) -> ReplayBuffer:
    """A replay buffer of a Reacher-like toy whose episodes last exactly one ``h``-step
    segment, so that every segment is a whole episode from its reset.

    Each episode has its own random target; the fingertip moves by the action. Observations:
    the target ``[2]`` and the fingertip-target vector ``[2]`` (both std ~0.1, as Reacher's),
    and two joint velocities ``[2]`` ~8x the action plus noise (std ~8, as Reacher's). The true
    reward is minus the fingertip's distance to the target, which only the small features
    carry."""
    buffer = ReplayBuffer(episodes * h, 1, 6, 2, 1)
    for _ in range(episodes):
        target = rng.uniform(-0.2, 0.2, 2)
        tip = rng.uniform(-0.2, 0.2, 2)
        for t in range(h):
            act = rng.uniform(-1, 1, 2).astype(np.float32)
            vel = 8.0 * act + rng.normal(0, 3, 2)
            obs = np.concatenate([target, tip - target, vel]).astype(np.float32)
            tip = tip + 0.02 * act
            reward = -float(np.linalg.norm(tip - target))
            next_obs = np.concatenate([target, tip - target, vel]).astype(np.float32)
            buffer.add(obs[None], act[None], np.array([reward]), np.array([False]),
                       next_obs[None], np.zeros((1, 1)), np.array([t]))  # fmt: skip
    return buffer
