"""The reward model's input standardisation (``--reward-input-norm``): the mean and 1/std of
each state-action feature, constants of a fit that the network never learns."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gapref.types import LabeledPairs

CONSTANT_FEATURE = 1e-6
"""Standard deviation under which an input feature counts as constant (not rescaled)."""


def input_scale(data: LabeledPairs) -> dict[str, jax.Array]:
    """The input standardisation of a fit (``input_norm``): ``input_shift`` and
    ``input_inv_scale`` ``[O + A]``, the mean and 1/std of each feature over every step of
    the labeled segments. A feature that does not vary there (std under
    :data:`CONSTANT_FEATURE`) is shifted only, so that it cannot blow up where it later does."""
    steps = [np.concatenate([data.obs1, data.act1], -1), np.concatenate([data.obs2, data.act2], -1)]
    return rows_scale(np.concatenate([s.reshape(-1, s.shape[-1]) for s in steps]))


def rows_scale(x: np.ndarray) -> dict[str, jax.Array]:
    """:func:`input_scale` of state-action rows ``x`` ``[N, O + A]``."""
    x = np.asarray(x, np.float64)
    std = x.std(0)
    inv = np.where(std > CONSTANT_FEATURE, 1.0 / np.maximum(std, CONSTANT_FEATURE), 1.0)
    return {
        "input_shift": jnp.asarray(x.mean(0), jnp.float32),
        "input_inv_scale": jnp.asarray(inv, jnp.float32),
    }
