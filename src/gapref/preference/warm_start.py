"""RIME's warm start of the reward model toward PEBBLE's pre-training reward (Cheng et al.
2024): its targets (the k-NN state entropy of every stored transition) and its regression."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gapref.preference.fit import Params
from gapref.preference.reward_config import RewardModelConfig
from gapref.preference.reward_fns import RewardSpec, member_rewards_fn
from gapref.preference.scaling import rows_scale
from gapref.rl.exploration import KNN_K, kth_distance

WARM_START_BATCH = 256
"""Transitions per member in each minibatch of the warm start (``--reward-warm-start``)."""

WARM_START_REFERENCE = 8192
"""Most stored states the warm start's k-NN distances are measured against (a uniform draw)."""


_kth_distance = jax.jit(kth_distance, static_argnames=("k",))


def intrinsic_targets(
    next_obs: np.ndarray, rng: np.random.Generator, k: int = KNN_K, chunk: int = 1024
) -> np.ndarray:
    """The pre-training's intrinsic reward of each stored transition, as RIME's warm start
    regresses r̂ onto it (Cheng et al. 2024): the k-NN state entropy log(1 + distance to the
    k-th nearest other state) of each of ``next_obs`` ``[N, O]`` among (up to
    :data:`WARM_START_REFERENCE` of) the stored ones, standardised over them and divided by
    its largest magnitude, so ``[N]`` float32 in [-1, 1]."""
    states = np.asarray(next_obs, np.float32)
    pick = rng.permutation(len(states))[:WARM_START_REFERENCE]
    reference = jnp.asarray(states[np.sort(pick)])
    kth = np.concatenate(
        [
            # k + 1: a state among the reference (all, up to its size) is its own nearest.
            np.asarray(_kth_distance(jnp.asarray(states[i : i + chunk]), reference, k + 1))
            for i in range(0, len(states), chunk)
        ]
    )
    entropy = np.log1p(kth.astype(np.float64))
    z = (entropy - entropy.mean()) / max(entropy.std(), 1e-8)
    return (z / max(np.abs(z).max(), 1e-8)).astype(np.float32)


@partial(jax.jit, static_argnums=(0,), donate_argnums=(1, 2))
def regress_steps(
    spec: RewardSpec,
    params: Params,
    opt_state: optax.OptState,
    x: jax.Array,
    target: jax.Array,
    idx: jax.Array,
) -> tuple[Params, optax.OptState, jax.Array]:
    """Adam steps of each member's squared error between its r̂(s, a) and ``target`` ``[N]``
    of state-actions ``x`` ``[N, O + A]``, step t on rows ``idx[t]`` ``[n, B]`` (a minibatch
    per member); RIME's warm start. Returns the parameters, the optimiser state and each
    step's loss (the members' summed mean squared errors) ``[T]``."""
    optimizer = spec.optimizer()

    def loss(p: Params, rows: jax.Array) -> jax.Array:
        return jnp.square(member_rewards_fn(p, x[rows]) - target[rows]).mean(-1).sum()

    def step(
        carry: tuple[Params, optax.OptState], rows: jax.Array
    ) -> tuple[tuple[Params, optax.OptState], jax.Array]:
        p, state = carry
        value, grads = jax.value_and_grad(loss)(p, rows)
        updates, state = optimizer.update(grads, state, p)
        return (optax.apply_updates(p, updates), state), value

    (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), idx)
    return params, opt_state, losses


def warm_start(
    spec: RewardSpec,
    params: Params,
    opt_state: optax.OptState,
    config: RewardModelConfig,
    transitions: tuple[np.ndarray, np.ndarray, np.ndarray],
    rng: np.random.Generator,
) -> tuple[Params, optax.OptState, float]:
    """``config.warm_start`` steps of :func:`regress_steps`: every member's r̂ on the stored
    transitions (obs ``[N, O]``, act ``[N, A]``, next obs ``[N, O]``) toward the intrinsic
    reward of their next states (:func:`intrinsic_targets`); with input standardisation, the
    inputs are first standardised over these rows. The parameters, the optimiser state and
    the last step's mean squared error per member."""
    obs, act, next_obs = transitions
    x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).astype(np.float32)
    target = intrinsic_targets(next_obs, rng)
    if config.input_norm:
        params = {**params, **rows_scale(x)}
    shape = (config.warm_start, config.ensemble_size, WARM_START_BATCH)
    idx = rng.integers(0, len(x), size=shape, dtype=np.int32)
    params, opt_state, losses = regress_steps(
        spec, params, opt_state, jnp.asarray(x), jnp.asarray(target), jnp.asarray(idx)
    )
    return params, opt_state, float(losses[-1]) / config.ensemble_size
