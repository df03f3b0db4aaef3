"""SAC's policy: a tanh-squashed diagonal Gaussian over the action box.

The actor network gives the pre-tanh Gaussian's mean and log-std; actions are squashed with
tanh and scaled into the env's box, and their log-density carries the change of variables.
"""

from __future__ import annotations

import math
from typing import cast

import jax
import jax.numpy as jnp

from gapref.rl.nets import Params
from gapref.rl.spec import SACSpec

_LOG2 = math.log(2.0)


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def pre_tanh_gaussian(
    spec: SACSpec, actor_params: Params, obs: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Mean and log-std ``[B, A]`` of the pre-tanh Gaussian."""
    return cast(tuple[jax.Array, jax.Array], spec.actor.apply(actor_params, obs))


def _squashed_log_prob(
    u: jax.Array, z: jax.Array, log_std: jax.Array, log_scale_sum: float
) -> jax.Array:
    """log N(u; mean, std) - log|d(scale tanh(u) + centre)/du|, summed over ``A``: ``[B]``.

    ``z = (u - mean) / std``; log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) is the stable
    form (no tanh saturation to 1).
    """
    per_dim = -0.5 * jnp.square(z) - log_std - 2.0 * (_LOG2 - u - jax.nn.softplus(-2.0 * u))
    return per_dim.sum(-1) - (_HALF_LOG_2PI * u.shape[-1] + log_scale_sum)


def sample_action(
    spec: SACSpec, actor_params: Params, obs: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """A reparameterised action ``[B, A]`` in the action box and its log-density ``[B]``."""
    mean, log_std = pre_tanh_gaussian(spec, actor_params, obs)
    scale, centre, log_scale_sum = spec.box()
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + jnp.exp(log_std) * eps
    return jnp.tanh(u) * scale + centre, _squashed_log_prob(u, eps, log_std, log_scale_sum)


def action_log_prob(
    spec: SACSpec, actor_params: Params, obs: jax.Array, act: jax.Array
) -> jax.Array:
    """log pi(act | obs) ``[B]`` of given actions ``[B, A]`` (clipped off the box's edges)."""
    mean, log_std = pre_tanh_gaussian(spec, actor_params, obs)
    scale, centre, log_scale_sum = spec.box()
    y = jnp.clip((act - centre) / scale, -1.0 + 1e-4, 1.0 - 1e-4)
    u = jnp.arctanh(y)
    return _squashed_log_prob(u, (u - mean) / jnp.exp(log_std), log_std, log_scale_sum)


def deterministic_action(spec: SACSpec, actor_params: Params, obs: jax.Array) -> jax.Array:
    """The squashed mean action ``[B, A]`` (for evaluation)."""
    mean, _ = pre_tanh_gaussian(spec, actor_params, obs)
    scale, centre, _ = spec.box()
    return jnp.tanh(mean) * scale + centre
