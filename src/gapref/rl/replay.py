"""The replay buffer the policy learner trains from: the host's columns
(:class:`gapref.data.replay.ReplayBuffer`) and the learner's device-held ones
(:class:`gapref.rl.buffers.Replay`) of the same rows.

The trainer's fused step (:meth:`gapref.rl.agent.SAC.add_update_act`) writes the device rows
and hands back a new :class:`~gapref.rl.buffers.Replay`, which the trainer assigns to
``learner``; :meth:`ReplayBuffer.add` writes the host columns of the same vector step. A
checkpoint keeps one copy of the observations and actions, the device's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from gapref.data.replay import HOST_OBS_COLUMNS, ReplayBuffer
from gapref.rl.buffers import (
    LabeledStates,
    Replay,
    replay_from_numpy,
    replay_init,
    replay_to_numpy,
)
from gapref.types import LabeledPairs

RewardFn = Callable[[jax.Array, jax.Array], jax.Array]
"""Maps obs ``[C, O]`` and act ``[C, A]`` to reward ``[C]``, on the device, in one call."""


class LearnerReplayBuffer(ReplayBuffer):
    """:class:`~gapref.data.replay.ReplayBuffer` with the learner's rows on the JAX device
    (``learner``), relabelled in one call when the reward model changes."""

    def __init__(
        self, capacity: int, n_envs: int, obs_dim: int, act_dim: int, state_dim: int
    ) -> None:
        super().__init__(capacity, n_envs, obs_dim, act_dim, state_dim)
        self.learner: Replay = replay_init(capacity * n_envs, obs_dim, act_dim)

    def state_dict(self) -> dict[str, object]:
        state = super().state_dict()
        for name in HOST_OBS_COLUMNS:  # the host's obs and actions are the learner's
            del state[name]
        return {**state, "learner": replay_to_numpy(self.learner)}

    def load_state_dict(self, state: dict[str, object]) -> None:
        learner = state["learner"]
        assert isinstance(learner, dict)
        self.learner = replay_from_numpy(learner)
        n = int(learner["size"])
        super().load_state_dict(
            {**state, **{name: np.asarray(learner[name])[:n] for name in HOST_OBS_COLUMNS}}
        )

    def relabel(self, reward_fn: RewardFn, absorbing_reward: float | None = None) -> None:
        """Overwrite the learner's reward of every row with ``reward_fn``, in one device call.

        ``absorbing_reward`` (DESIGN.md: termination is an absorbing state): the reward of
        the absorbing state every terminal row leads into, the reward model's own learned
        value for the padding of segments that reach a fall (a segment's padding, see
        :meth:`~gapref.data.replay.ReplayBuffer.sample_segments`). None: 0, so that a fall
        is worth 0 from there on.
        """
        learner = self.learner
        reward = reward_fn(learner.obs, learner.act)
        held = 0.0 if absorbing_reward is None else float(absorbing_reward)
        self.learner = dataclasses.replace(
            learner, reward=reward, absorbing_reward=learner.terminal * jnp.float32(held)
        )


def label_rows(most_labels: int, segment_length: int) -> int:
    """The rows the eq. 8 term's states are padded to: what ``most_labels`` pairs of
    ``segment_length``-step segments fill, to the next power of two."""
    return 1 << (most_labels * segment_length - 1).bit_length()


def labeled_states(data: LabeledPairs, most_labels: int | None = None) -> LabeledStates | None:
    """States of labeled segments, split by preference, for the eq. 8 actor term.

    From each decided pair the preferred segment gives its states; the other gives its states
    and the actions taken. "Equal" pairs give nothing; None when no pair is decided.
    ``most_labels``: the labels the run may ever hold (its budget); the rows are then padded
    to what that many pairs' segments fill, so that one shape, and one compilation of the
    updates, serves the whole run (the updates draw from the real rows only, so the padding
    changes no number); None, or more labels than that: the next power of two.
    """
    first = data.p > 0.5
    second = data.p < 0.5
    if not (first.any() or second.any()):
        return None

    def steps(a: np.ndarray) -> np.ndarray:
        return a.reshape(-1, a.shape[-1])

    capacity = None
    if most_labels is not None and most_labels >= len(data.p):
        capacity = label_rows(most_labels, data.obs1.shape[1])
    return LabeledStates.from_arrays(
        steps(np.concatenate([data.obs1[first], data.obs2[second]])),
        steps(np.concatenate([data.obs2[first], data.obs1[second]])),
        steps(np.concatenate([data.act2[first], data.act1[second]])),
        capacity,
    )
