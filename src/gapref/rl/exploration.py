"""PEBBLE's unsupervised pre-training reward (Lee et al. 2021): the k-NN state entropy that
the policy learner explores with before the first labels."""

from __future__ import annotations

import jax
import jax.numpy as jnp

KNN_K = 5
"""The k of PEBBLE's k-nearest-neighbour state entropy (Lee et al. 2021 use 5)."""


KNN_REFERENCE = 1024
"""Stored states each update's k-NN distances are measured against (a fresh uniform draw)."""


def state_entropy_reward(obs: jax.Array, reference: jax.Array, k: int = KNN_K) -> jax.Array:
    """PEBBLE's intrinsic reward ``[B]``: log(1 + distance from each of ``obs`` ``[B, O]`` to
    its k-th nearest neighbour among ``reference`` ``[K, O]``), divided by its standard
    deviation over the batch (PEBBLE divides by a running one). It is high where states are
    rare, so maximising it spreads the states the policy visits (a particle estimate of the
    state entropy, Singh et al. 2003; Liu & Abbeel 2021)."""
    reward = jnp.log1p(kth_distance(obs, reference, k))
    return jax.lax.stop_gradient(reward / (reward.std() + 1e-6))


def kth_distance(obs: jax.Array, reference: jax.Array, k: int) -> jax.Array:
    """The distance ``[B]`` from each of ``obs`` ``[B, O]`` to its k-th nearest neighbour among
    ``reference`` ``[K, O]``."""
    d2 = (
        jnp.square(obs).sum(-1, keepdims=True)
        - 2.0 * obs @ reference.T
        + jnp.square(reference).sum(-1)[None, :]
    )
    kth = -jax.lax.top_k(-d2, k)[0][:, -1]  # the k-th smallest squared distance
    return jnp.sqrt(jnp.maximum(kth, 0.0))
