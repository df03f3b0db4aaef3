"""The discriminator's pure functions (paper eq. 1): its loss, the counter-based dropout
noise, the per-step MLP with dropout, and :class:`DiscriminatorSpec`, the constant its fit is
compiled for. :class:`gapref.preference.discriminator.Discriminator` holds the state and calls
these; a test can call each alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import cast

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from gapref.preference.fit import PairData, Params, init_torch_uniform
from gapref.rl.nets import Dense


def discriminator_loss(
    logits: tuple[jax.Array, jax.Array], p: jax.Array, mask: jax.Array | None = None
) -> jax.Array:
    """Eq. 1 as a loss: −E_{D_p} log Y(τ) − E_{D_np} log(1 − Y(τ)).

    For each decided pair, the preferred segment (first if p = 1, second if p = 0) is a
    positive and the other a negative; both terms are means over the batch's segments.
    ``logits`` are (ℓ(τ1), ℓ(τ2)), each ``[N]``, ``p`` ``[N]``; ``mask`` ``[N]`` (1.0 real,
    0.0 padding) drops padded pairs from the means.
    """
    l1, l2 = logits
    first_preferred = (p > 0.5).astype(l1.dtype)
    ce = optax.sigmoid_binary_cross_entropy(l1, first_preferred) + (
        optax.sigmoid_binary_cross_entropy(l2, 1.0 - first_preferred)
    )
    if mask is None:
        return ce.mean() / 2.0
    return (ce * mask).sum() / (2.0 * jnp.maximum(mask.sum(), 1.0))


def _lowbias32(x: jax.Array) -> jax.Array:
    """C. Wellons' "lowbias32" integer hash: a bijection of uint32 with near-ideal avalanche."""
    x = (x ^ (x >> 16)) * jnp.uint32(0x7FEB352D)
    x = (x ^ (x >> 15)) * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def dropout_noise(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Uniform-looking uint32 bits ``shape`` for dropout masks, drawn from ``key``.

    One threefry draw makes a 32-bit seed; each element's bits are then
    ``lowbias32(lowbias32(index) ^ seed)``. Why not ``jax.random.bits`` for all of them:
    threefry costs about 20 ns a number on one CPU core, and a minibatch of 32 pairs of
    50-step segments needs 410k of them per step, 8 ms, more than the network's own forward
    and backward pass (3.5 ms); the hash costs under 1 ns a number. Dropout needs
    independent-looking bits, not a cryptographic generator.
    """
    seed = jax.random.bits(key, (), jnp.uint32)
    index = jax.lax.iota(jnp.uint32, math.prod(shape)).reshape(shape)
    return _lowbias32(_lowbias32(index) ^ seed)


class DropoutMLP(nn.Module):
    """ReLU MLP with dropout after each hidden layer: ``[..., in]`` -> ``[..., 1]``.

    :class:`gapref.rl.nets.MLP` has no dropout. The dropout noise is an input, ``noise``
    ``[..., sum(hidden)]`` uint32 from :func:`dropout_noise` (``None``: no dropout), rather
    than ``nn.Dropout``'s threefry draw per layer (see :func:`dropout_noise` for why). A unit
    is dropped with probability ``dropout`` and the rest scaled by 1 / (1 − dropout), as
    torch's ``Dropout`` does.
    """

    hidden: tuple[int, ...]
    """Hidden layer sizes."""
    dropout: float
    """Dropout rate while training."""

    @nn.compact
    def __call__(self, x: jax.Array, noise: jax.Array | None = None) -> jax.Array:
        threshold = jnp.uint32(min(round(self.dropout * 2.0**32), 2**32 - 1))
        start = 0
        for size in self.hidden:
            x = nn.relu(Dense(size)(x))
            if noise is not None and self.dropout > 0.0:
                keep = noise[..., start : start + size] >= threshold
                x = jnp.where(keep, x / (1.0 - self.dropout), 0.0)
            start += size
        return Dense(1)(x)


@dataclass(frozen=True)
class DiscriminatorSpec:
    """What jit treats as a constant (hashable); also the fit's
    :class:`gapref.preference.fit.Objective`."""

    in_dim: int
    hidden: tuple[int, ...]
    dropout: float
    lr: float
    weight_decay: float

    @property
    def net(self) -> DropoutMLP:
        return DropoutMLP(self.hidden, self.dropout)

    def optimizer(self) -> optax.GradientTransformation:
        # Decoupled weight decay scaled by lr, as torch's AdamW.
        return optax.adamw(self.lr, weight_decay=self.weight_decay)

    def logits(self, params: Params, x: jax.Array, key: jax.Array | None = None) -> jax.Array:
        """ℓ(τ) ``[N]`` for segments ``x`` ``[N, H, O + A]``: the mean per-step logit.
        With ``key`` dropout is on (training), without it off."""
        noise = None if key is None else dropout_noise(key, (*x.shape[:-1], sum(self.hidden)))
        out = cast(jax.Array, self.net.apply(params, x, noise))
        return out[..., 0].mean(-1)

    def loss(
        self, params: Params, data: PairData, idx: jax.Array, mask: jax.Array, key: jax.Array
    ) -> jax.Array:
        """Eq. 1 on the minibatch of pairs ``idx`` ``[B]``, dropout on."""
        both = jnp.concatenate([data.x1[idx], data.x2[idx]])  # one pass: [2B, H, D]
        l1, l2 = jnp.split(self.logits(params, both, key), 2)
        return discriminator_loss((l1, l2), data.p[idx], mask)

    def watch_loss(
        self, params: Params, data: PairData, idx: jax.Array, mask: jax.Array
    ) -> jax.Array:
        """The pairwise NLL of σ(ℓ1 − ℓ2) (T = 1) on the held-out pairs ``idx`` ``[W]``."""
        l1 = self.logits(params, data.x1[idx])
        l2 = self.logits(params, data.x2[idx])
        ce = optax.sigmoid_binary_cross_entropy(l1 - l2, data.p[idx])
        return (ce * mask).sum() / jnp.maximum(mask.sum(), 1.0)


@partial(jax.jit, static_argnums=(0,))
def init_params(spec: DiscriminatorSpec, key: jax.Array) -> tuple[Params, optax.OptState]:
    """A fresh network (torch's init, as :class:`Dense`'s) and zero AdamW moments."""
    params = init_torch_uniform(spec.net, key, jnp.zeros((1, 1, spec.in_dim), jnp.float32))
    return params, spec.optimizer().init(params)


@partial(jax.jit, static_argnums=(0,))
def eval_logits(spec: DiscriminatorSpec, params: Params, x: jax.Array) -> jax.Array:
    """ℓ(τ) ``[N]`` of segments ``[N, H, D]``, dropout off."""
    return spec.logits(params, x)


def gan_loss_literal(
    returns1: jax.Array, returns2: jax.Array, y1: jax.Array, y2: jax.Array
) -> jax.Array:
    """Eq. 6 exactly as printed, with the discriminator's independent Y(τ1), Y(τ2), per pair.

    −[Y1 log P̂(τ1≻τ2) + (1−Y1) log P̂(τ2≻τ1)] − [Y2 log P̂(τ2≻τ1) + (1−Y2) log P̂(τ1≻τ2)].
    Collecting terms, this is exactly 2·CE(P̂, (1 + Y1 − Y2)/2): the trainer stores that soft
    label and doubles its weight (docs/method.md); this function is kept to test that reading.
    All arguments ``[N]``; returns ``[N]``.
    """
    log_p12 = jax.nn.log_sigmoid(returns1 - returns2)
    log_p21 = jax.nn.log_sigmoid(returns2 - returns1)
    return -(y1 * log_p12 + (1 - y1) * log_p21) - (y2 * log_p21 + (1 - y2) * log_p12)
