"""What the learner reads, on the device: minibatches, the labeled states of eq. 8, and the
replay buffer itself, so that a jitted call can sample its own minibatches."""

from __future__ import annotations

from functools import partial
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


class Batch(struct.PyTreeNode):
    """A minibatch of transitions.

    obs/next_obs ``[B, O]``, act ``[B, A]``, reward ``[B]``, terminal ``[B]`` (1.0 where the
    episode terminated; a time-limit truncation is 0.0 and bootstraps), absorbing_reward
    ``[B]``: on a terminal row, the reward of every step spent in the absorbing state the
    episode ended in (0.0 elsewhere, and for the true reward, which pays nothing after a fall).
    """

    obs: jax.Array
    act: jax.Array
    reward: jax.Array
    terminal: jax.Array
    next_obs: jax.Array
    absorbing_reward: jax.Array

    @classmethod
    def of(
        cls,
        obs: jax.Array | np.ndarray,
        act: jax.Array | np.ndarray,
        reward: jax.Array | np.ndarray,
        terminal: jax.Array | np.ndarray,
        next_obs: jax.Array | np.ndarray,
        absorbing_reward: jax.Array | np.ndarray | None = None,
    ) -> Batch:
        """Rows from arrays of any float-like dtype (a vector step's, say); a missing
        ``absorbing_reward`` is 0 (the true reward's)."""
        if absorbing_reward is None:
            absorbing_reward = np.zeros(len(obs), np.float32)
        columns = (obs, act, reward, terminal, next_obs, absorbing_reward)
        return cls(*(cast(jax.Array, column) for column in columns))


class PreferenceBatch(struct.PyTreeNode):
    """States of labeled segments for the preference-shaped actor term (paper eq. 8).

    preferred_obs ``[B, O]``: states of preferred segments; nonpreferred_obs ``[B, O]`` and
    nonpreferred_act ``[B, A]``: states and the actions taken in non-preferred segments;
    ``active`` (0-d float32): 1.0, or 0.0 when drawn from no labeled state at all (the term
    is then off: its rows are padding).
    """

    preferred_obs: jax.Array
    nonpreferred_obs: jax.Array
    nonpreferred_act: jax.Array
    active: jax.Array = struct.field(default_factory=lambda: jnp.float32(1.0))


class LabeledStates(struct.PyTreeNode):
    """Every labeled state, on the device, to draw :class:`PreferenceBatch` es from in a jit.

    preferred_obs ``[P, O]``; nonpreferred_obs ``[Q, O]`` and nonpreferred_act ``[Q, A]``,
    of which the first ``preferred_count`` / ``nonpreferred_count`` rows (0-d int32, both
    positive) are real and the rest padding. Build it with :meth:`from_arrays`, once per
    feedback round: padding to a capacity keeps the shapes, so a round's new labels do not
    recompile the jitted updates.
    """

    preferred_obs: jax.Array
    nonpreferred_obs: jax.Array
    nonpreferred_act: jax.Array
    preferred_count: jax.Array
    nonpreferred_count: jax.Array

    @classmethod
    def none(cls, rows: int, obs_dim: int, act_dim: int) -> LabeledStates:
        """No labeled state yet, padded to ``rows``: the eq. 8 term is off (its batches are
        drawn inactive) but the shapes are those the labels will fill, so the jitted updates
        compile once for the run."""
        zeros = jnp.zeros((rows, obs_dim), jnp.float32)
        count = jnp.asarray(0, jnp.int32)
        act = jnp.zeros((rows, act_dim), jnp.float32)
        return cls(zeros, zeros, act, count, count)

    @classmethod
    def from_arrays(
        cls,
        preferred_obs: np.ndarray,
        nonpreferred_obs: np.ndarray,
        nonpreferred_act: np.ndarray,
        capacity: int | None = None,
    ) -> LabeledStates:
        """Pad ``[P, O]``, ``[Q, O]``, ``[Q, A]`` to ``capacity`` rows (default: the smallest
        power of two >= max(P, Q), so shapes change, and the updates recompile, rarely)."""
        p, q = len(preferred_obs), len(nonpreferred_obs)
        if p == 0 or q == 0 or len(nonpreferred_act) != q:
            raise ValueError(
                f"labeled states need preferred and non-preferred rows (got {p} preferred, "
                f"{q} non-preferred states and {len(nonpreferred_act)} actions)"
            )
        rows = capacity if capacity is not None else 1 << (max(p, q) - 1).bit_length()
        if rows < max(p, q):
            raise ValueError(f"capacity {rows} is below the {max(p, q)} labeled states given")

        def pad(a: np.ndarray) -> jax.Array:
            a = np.asarray(a, np.float32)
            return jnp.asarray(
                np.concatenate([a, np.zeros((rows - len(a), *a.shape[1:]), a.dtype)])
            )

        return cls(
            preferred_obs=pad(preferred_obs),
            nonpreferred_obs=pad(nonpreferred_obs),
            nonpreferred_act=pad(nonpreferred_act),
            preferred_count=jnp.asarray(p, jnp.int32),
            nonpreferred_count=jnp.asarray(q, jnp.int32),
        )


class Replay(struct.PyTreeNode):
    """Circular buffer of the learner's columns, on the device; capacity ``C`` rows.

    obs/next_obs ``[C, O]``, act ``[C, A]``, reward ``[C]`` (what the learner trains on: set it
    from the reward model with ``replay.replace(reward=...)`` after a relabel computed
    outside), terminal ``[C]`` (terminated, not truncated), absorbing_reward ``[C]`` (see
    :class:`Batch`; set by a relabel too), ``size`` (rows filled) and ``pos``
    (next row written), 0-d int32. Adding N rows per vector step keeps the host buffer's
    layout ``row = (t % capacity) * n_envs + env`` when ``C`` is a multiple of N. Episode
    bookkeeping, true reward and sim states stay on the host, out of the learner's reach.
    """

    obs: jax.Array
    act: jax.Array
    reward: jax.Array
    terminal: jax.Array
    next_obs: jax.Array
    absorbing_reward: jax.Array
    size: jax.Array
    pos: jax.Array

    @property
    def capacity(self) -> int:
        return int(self.reward.shape[0])


def replay_init(capacity: int, obs_dim: int, act_dim: int) -> Replay:
    """An empty buffer of ``capacity`` rows."""
    f32 = jnp.float32
    return Replay(
        obs=jnp.zeros((capacity, obs_dim), f32),
        act=jnp.zeros((capacity, act_dim), f32),
        reward=jnp.zeros((capacity,), f32),
        terminal=jnp.zeros((capacity,), f32),
        next_obs=jnp.zeros((capacity, obs_dim), f32),
        absorbing_reward=jnp.zeros((capacity,), f32),
        size=jnp.zeros((), jnp.int32),
        pos=jnp.zeros((), jnp.int32),
    )


def _replay_add(replay: Replay, rows: Batch) -> Replay:
    n = rows.obs.shape[0]
    capacity = replay.capacity
    at = (replay.pos + jnp.arange(n)) % capacity
    written = {
        name: getattr(replay, name).at[at].set(jnp.asarray(getattr(rows, name), jnp.float32))
        for name in LEARNER_COLUMNS
    }
    return replay.replace(
        **written, size=jnp.minimum(replay.size + n, capacity), pos=(replay.pos + n) % capacity
    )


@partial(jax.jit, donate_argnums=(0,))
def replay_add(
    replay: Replay,
    obs: jax.Array,
    act: jax.Array,
    reward: jax.Array,
    terminal: jax.Array,
    next_obs: jax.Array,
    absorbing_reward: jax.Array | None = None,
) -> Replay:
    """Store N rows (one vector step): obs/next_obs ``[N, O]``, act ``[N, A]``,
    reward/terminal/absorbing_reward ``[N]`` (the last 0 if not given), N <= capacity; the
    oldest rows are overwritten once full. ``replay`` is donated (updated in place)."""
    return _replay_add(replay, Batch.of(obs, act, reward, terminal, next_obs, absorbing_reward))


LEARNER_COLUMNS = ("obs", "act", "reward", "terminal", "next_obs", "absorbing_reward")
"""The per-row columns of :class:`Replay`."""


def replay_to_numpy(replay: Replay) -> dict[str, np.ndarray | int]:
    """The filled rows as numpy arrays plus ``capacity``/``size``/``pos`` (for a checkpoint)."""
    n = int(replay.size)
    out: dict[str, np.ndarray | int] = {
        name: np.asarray(getattr(replay, name)[:n]) for name in LEARNER_COLUMNS
    }
    return out | {"capacity": replay.capacity, "size": n, "pos": int(replay.pos)}


def replay_from_numpy(saved: dict[str, Any]) -> Replay:
    """Inverse of :func:`replay_to_numpy`."""
    obs = np.asarray(saved["obs"])
    replay = replay_init(int(saved["capacity"]), obs.shape[1], np.asarray(saved["act"]).shape[1])
    n = int(saved["size"])
    return replay.replace(
        **{
            name: getattr(replay, name).at[:n].set(np.asarray(saved[name]))
            for name in LEARNER_COLUMNS
            if name in saved  # a checkpoint from before absorbing states: zeros, as it trained
        },
        size=jnp.asarray(n, jnp.int32),
        pos=jnp.asarray(int(saved["pos"]), jnp.int32),
    )


@partial(jax.jit, static_argnames=("batch_size", "recent", "recent_rows"))
def sample_batch(
    replay: Replay, key: jax.Array, batch_size: int, recent: int = 0, recent_rows: int = 1
) -> Batch:
    """``batch_size`` rows drawn uniformly, with replacement, from rows ``[0, size)``; with
    ``recent`` > 0, the last ``recent`` of them from the ``recent_rows`` newest rows instead
    (QPA's hybrid replay). ``size`` must be positive.
    """
    if recent == 0:
        idx = jax.random.randint(key, (batch_size,), 0, replay.size)
    else:
        old_key, new_key = jax.random.split(key)
        old = jax.random.randint(old_key, (batch_size - recent,), 0, replay.size)
        back = jax.random.randint(new_key, (recent,), 0, jnp.minimum(recent_rows, replay.size))
        idx = jnp.concatenate([old, (replay.pos - 1 - back) % replay.capacity])
    return Batch(
        obs=replay.obs[idx],
        act=replay.act[idx],
        reward=replay.reward[idx],
        terminal=replay.terminal[idx],
        next_obs=replay.next_obs[idx],
        absorbing_reward=replay.absorbing_reward[idx],
    )


@partial(jax.jit, static_argnames=("batch_size",))
def sample_preference_batch(
    labeled: LabeledStates, key: jax.Array, batch_size: int
) -> PreferenceBatch:
    """``batch_size`` preferred states and, independently, ``batch_size`` non-preferred
    state-action pairs, uniform with replacement from the real (unpadded) rows; inactive
    (padding rows) when there are none (:meth:`LabeledStates.none`)."""
    i_key, j_key = jax.random.split(key)
    p, q = labeled.preferred_count, labeled.nonpreferred_count
    i = jax.random.randint(i_key, (batch_size,), 0, jnp.maximum(p, 1))
    j = jax.random.randint(j_key, (batch_size,), 0, jnp.maximum(q, 1))
    return PreferenceBatch(
        preferred_obs=labeled.preferred_obs[i],
        nonpreferred_obs=labeled.nonpreferred_obs[j],
        nonpreferred_act=labeled.nonpreferred_act[j],
        active=((p > 0) & (q > 0)).astype(jnp.float32),
    )
