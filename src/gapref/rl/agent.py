"""The learner's jitted calls over many steps, and :class:`SAC`, its state behind numpy.

:func:`update_many` takes the N gradient steps of one vector step in one jitted call,
sampling its minibatches from the device replay buffer; :func:`add_update_act` stores the
vector step, takes its updates and draws the next actions, one dispatch and one
device-to-host copy per env step.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import flax.serialization
import jax
import jax.extend.core as jax_core
import jax.numpy as jnp
import numpy as np

from gapref.rl.buffers import (
    Batch,
    LabeledStates,
    Replay,
    _replay_add,
    sample_batch,
    sample_preference_batch,
)
from gapref.rl.exploration import KNN_REFERENCE, state_entropy_reward
from gapref.rl.nets import Metrics, Params
from gapref.rl.policy import deterministic_action, sample_action
from gapref.rl.sac import SACState, _update_parts, init_state
from gapref.rl.spec import SACConfig, SACSpec


def step_keys(key: jax.Array, i: int | jax.Array) -> tuple[jax.Array, jax.Array]:
    """The sampling key and the update key of gradient step ``i`` of :func:`update_many`.

    Step i draws its minibatch with ``sample_batch(replay, sample_key, batch_size)`` (and its
    preference batch, if any, with ``fold_in(sample_key, 1)``) and passes ``update_key`` to
    :func:`gapref.rl.sac.update`, so a test can replay the same steps one by one.
    """
    sample_key, update_key = jax.random.split(jax.random.fold_in(key, i))
    return sample_key, update_key


def _update_many(
    state: SACState,
    replay: Replay,
    key: jax.Array,
    num_updates: int | jax.Array,
    labeled: LabeledStates | None,
    intrinsic: jax.Array | bool | None = None,
) -> tuple[SACState, Metrics]:
    config = state.spec.config
    batch_size = config.batch_size
    recent = min(batch_size, round(config.replay_recent_share * batch_size))

    def step(i: int | jax.Array, state: SACState) -> tuple[SACState, Metrics, Metrics]:
        sample_key, update_key = step_keys(key, i)
        batch = sample_batch(replay, sample_key, batch_size, recent, config.replay_recent_rows)
        if intrinsic is not None and intrinsic is not False:
            # PEBBLE's pre-training: the reward is the k-NN state entropy of s'.
            def entropy_reward() -> jax.Array:
                ref_key = jax.random.fold_in(sample_key, 2)
                ref = replay.next_obs[jax.random.randint(ref_key, (KNN_REFERENCE,), 0, replay.size)]
                return state_entropy_reward(batch.next_obs, ref)

            reward = jax.lax.cond(intrinsic, entropy_reward, lambda: batch.reward)
            batch = batch.replace(reward=reward, absorbing_reward=batch.absorbing_reward * 0)
        pref = None
        if labeled is not None:
            pref = sample_preference_batch(labeled, jax.random.fold_in(sample_key, 1), batch_size)
        return _update_parts(state, batch, update_key, pref)

    Carry = tuple[SACState, Metrics, Metrics]
    # One trace of the step gives both the metrics' shapes (the loop's carry) and the loop's
    # body, which replays the traced primitives: tracing the update through flax costs
    # seconds at every compilation, and eval_shape would have traced it a second time.
    traced, shapes = jax.make_jaxpr(step, return_shape=True)(jnp.int32(0), state)
    replay_step = jax_core.jaxpr_as_fun(traced)
    out_tree = jax.tree.structure(shapes)

    def one_step(i: jax.Array, carry: Carry) -> Carry:
        out = replay_step(i, *jax.tree.leaves(carry[0]))
        state, critic_metrics, actor_metrics = jax.tree.unflatten(out_tree, out)
        add = partial(jax.tree.map, jnp.add)
        return state, add(carry[1], critic_metrics), add(carry[2], actor_metrics)

    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes[1:])
    # A Python-int count becomes a scan (unrolled by XLA when it is 1); a traced one a while.
    state, critic_sum, actor_sum = jax.lax.fori_loop(0, num_updates, one_step, (state, *zeros))
    # The actor's metrics are the mean over the steps that moved it (policy_delay);
    # ``actor_updates`` stays a count: 0 when none did.
    count = jnp.maximum(num_updates, 1).astype(jnp.float32)
    actor_count = jnp.maximum(actor_sum["actor_updates"], 1.0)
    actor_mean = {k: v if k == "actor_updates" else v / actor_count for k, v in actor_sum.items()}
    return state, jax.tree.map(lambda m: m / count, critic_sum) | actor_mean


@partial(jax.jit, static_argnames=("num_updates",), donate_argnums=(0,))
def update_many(
    state: SACState,
    replay: Replay,
    key: jax.Array,
    num_updates: int,
    labeled: LabeledStates | None = None,
) -> tuple[SACState, Metrics]:
    """``num_updates`` gradient steps, each on a fresh uniform minibatch of ``replay``.

    One jitted call (a loop inside XLA); keys per step as :func:`step_keys` says. With
    ``labeled``, every step also takes the eq. 8 term on a preference batch. Metrics: the mean
    over the steps. ``state`` is donated.
    """
    return _update_many(state, replay, key, num_updates, labeled)


def _add_update_act(
    state: SACState,
    replay: Replay,
    rows: Batch,
    policy_obs: jax.Array,
    key: jax.Array,
    num_updates: int | jax.Array,
    labeled: LabeledStates | None,
    intrinsic: jax.Array | bool | None = None,
) -> tuple[SACState, Replay, jax.Array, Metrics]:
    update_key, act_key = jax.random.split(key)
    replay = _replay_add(replay, rows)
    # num_updates is traced, so the updates are a while loop that XLA cannot unroll. Unrolled
    # (a static count of 1), XLA fuses the row write into the minibatch gathers, which then
    # read the buffer from before the write, so the whole buffer gets copied (~1 ms per 100k
    # rows per call, measured; an optimization_barrier does not stop it on CPU).
    state, metrics = _update_many(state, replay, update_key, num_updates, labeled, intrinsic)
    action, _ = sample_action(
        state.spec, state.actor_params, policy_obs.astype(jnp.float32), act_key
    )
    return state, replay, action, metrics


@partial(jax.jit, donate_argnums=(0, 1))
def add_update_act(
    state: SACState,
    replay: Replay,
    rows: Batch,
    policy_obs: jax.Array,
    key: jax.Array,
    num_updates: int | jax.Array,
    labeled: LabeledStates | None = None,
) -> tuple[SACState, Replay, jax.Array, Metrics]:
    """One env step's learner work in one call: store, update, act.

    Stores the vector step's ``rows`` (as :func:`~gapref.rl.buffers.replay_add`), takes
    ``num_updates`` gradient steps (as :func:`update_many`, with the first of
    ``jax.random.split(key)``) and samples the next actions ``[N, A]`` for ``policy_obs``
    ``[N, O]`` with the updated actor (the second). ``policy_obs`` is ``rows.next_obs``
    except where an episode ended and the env reset. ``num_updates`` is traced, not static:
    one compilation serves every count (0 included, for steps before learning starts).
    ``state`` and ``replay`` are donated.
    """
    return _add_update_act(state, replay, rows, policy_obs, key, num_updates, labeled)


@partial(jax.jit, static_argnames=("spec", "deterministic"))
def act(
    spec: SACSpec,
    actor_params: Params,
    obs: jax.Array,
    key: jax.Array,
    deterministic: bool = False,
) -> jax.Array:
    """Actions ``[N, A]`` in the action box for obs ``[N, O]``: sampled, or the squashed mean."""
    obs = obs.astype(jnp.float32)
    if deterministic:
        return deterministic_action(spec, actor_params, obs)
    return sample_action(spec, actor_params, obs, key)[0]


@partial(jax.jit, static_argnames=("spec", "deterministic"))
def _act_split(
    spec: SACSpec, actor_params: Params, obs: jax.Array, key: jax.Array, deterministic: bool
) -> tuple[jax.Array, jax.Array]:
    key, sub = jax.random.split(key)
    return act(spec, actor_params, obs, sub, deterministic), key


@partial(jax.jit, static_argnames=("num_updates",), donate_argnums=(0,))
def _update_many_split(
    state: SACState,
    replay: Replay,
    key: jax.Array,
    num_updates: int,
    labeled: LabeledStates | None,
) -> tuple[SACState, Metrics, jax.Array]:
    key, sub = jax.random.split(key)
    state, metrics = _update_many(state, replay, sub, num_updates, labeled)
    return state, metrics, key


@partial(jax.jit, donate_argnums=(0, 1))
def _add_update_act_split(
    state: SACState,
    replay: Replay,
    rows: Batch,
    policy_obs: jax.Array,
    key: jax.Array,
    num_updates: int | jax.Array,
    labeled: LabeledStates | None,
    intrinsic: jax.Array | None,
) -> tuple[SACState, Replay, jax.Array, Metrics, jax.Array]:
    key, sub = jax.random.split(key)
    out = _add_update_act(state, replay, rows, policy_obs, sub, num_updates, labeled, intrinsic)
    return (*out, key)


class SAC:
    """The learner's state and its key, behind numpy in and numpy out.

    The key is split inside each jitted call (it comes back with the result), so a call costs
    one dispatch. ``state_dict`` / ``load_state_dict`` give plain numpy pytrees for pickling.
    """

    def __init__(
        self,
        obs_dim: int,
        act_low: np.ndarray,
        act_high: np.ndarray,
        config: SACConfig,
        key: jax.Array,
    ) -> None:
        self.spec = SACSpec.from_box(obs_dim, act_low, act_high, config)
        init_key, self._key = jax.random.split(key)
        self.state = init_state(self.spec, init_key)

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions ``[N, A]`` for observations ``[N, O]``."""
        action, self._key = _act_split(
            self.spec, self.state.actor_params, obs, self._key, deterministic
        )
        return np.asarray(action)

    def update_many(self, replay: Replay, n: int, labeled: LabeledStates | None = None) -> Metrics:
        """``n`` gradient steps on minibatches of ``replay`` (see :func:`update_many`)."""
        self.state, metrics, self._key = _update_many_split(
            self.state, replay, self._key, n, labeled
        )
        return metrics

    def add_update_act(
        self,
        replay: Replay,
        obs: np.ndarray,
        act: np.ndarray,
        reward: np.ndarray,
        terminal: np.ndarray,
        next_obs: np.ndarray,
        policy_obs: np.ndarray,
        n: int,
        labeled: LabeledStates | None = None,
        absorbing_reward: np.ndarray | None = None,
        intrinsic: bool | None = None,
    ) -> tuple[Replay, np.ndarray, Metrics]:
        """Store a vector step, take ``n`` updates, return the next actions (see
        :func:`add_update_act`). ``replay`` is donated: keep the returned one.

        ``intrinsic`` (PEBBLE's pre-training): the updates learn from the k-NN state entropy
        of the stored states instead of their reward
        (:func:`gapref.rl.exploration.state_entropy_reward`). A run that ever pre-trains passes
        a bool every step (one compilation serves both); None leaves the switch out of the
        compiled call."""
        self.state, replay, action, metrics, self._key = _add_update_act_split(
            self.state,
            replay,
            Batch.of(obs, act, reward, terminal, next_obs, absorbing_reward),
            policy_obs,
            self._key,
            n,
            labeled,
            None if intrinsic is None else jnp.asarray(intrinsic),
        )
        return replay, np.asarray(action), metrics

    def reset_critics(self) -> None:
        """Fresh critics, target critics and critic optimiser (PEBBLE, after pre-training: the
        critics learned the value of the intrinsic reward, not of r̂). The actor, the
        temperature and their optimisers are kept."""
        self._key, sub = jax.random.split(self._key)
        fresh = init_state(self.spec, sub)
        self.state = self.state.replace(
            critic_params=fresh.critic_params,
            target_critic_params=fresh.target_critic_params,
            critic_stats=fresh.critic_stats,
            critic_opt_state=fresh.critic_opt_state,
        )

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimiser moments, temperature, step and key as numpy arrays."""
        state = flax.serialization.to_state_dict(self.state)
        return {"state": jax.tree.map(np.asarray, state), "key": np.asarray(_key_data(self._key))}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave, into a SAC of the same sizes."""
        state = dict(saved["state"])
        # A checkpoint from before CrossQ has no critic_stats: a SAC's are empty.
        state.setdefault("critic_stats", {})
        restored = flax.serialization.from_state_dict(self.state, state)
        mine = jax.tree.map(jnp.shape, self.state)
        theirs = jax.tree.map(np.shape, restored)
        if mine != theirs:
            raise ValueError(
                "the checkpoint's SAC has other network or action sizes than this one "
                f"(obs {self.spec.obs_dim}, act {self.spec.act_dim}, "
                f"actor {self.spec.config.actor_hidden}, critic {self.spec.config.critic_hidden})"
            )
        self.state = jax.tree.map(jnp.asarray, restored)
        data = jnp.asarray(saved["key"])
        if _is_typed_key(self._key):
            data = jax.random.wrap_key_data(data, impl=jax.random.key_impl(self._key))
        self._key = data


def _is_typed_key(key: jax.Array) -> bool:
    return jnp.issubdtype(key.dtype, jax.dtypes.prng_key)


def _key_data(key: jax.Array) -> jax.Array:
    return jax.random.key_data(key) if _is_typed_key(key) else key
