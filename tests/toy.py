"""A toy preference problem shared by the tests: the true reward is linear in the state."""

from __future__ import annotations

import numpy as np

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
    labels = OracleTeacher().label(pairs, rng)
    return LabeledPairs(
        obs1=np.stack([a.obs for a, _ in pairs]),
        act1=np.stack([a.act for a, _ in pairs]),
        obs2=np.stack([b.obs for _, b in pairs]),
        act2=np.stack([b.act for _, b in pairs]),
        p=np.array([lab.p for lab in labels], np.float32),
        sources=np.array([source] * len(pairs)),
        query_ids=np.arange(len(pairs)),
    )
