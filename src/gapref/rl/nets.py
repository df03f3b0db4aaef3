"""Small flax (linen) networks shared by SAC, the reward model and the discriminator.

An ensemble of ``n`` MLPs is one module whose parameters carry a leading ``[n]`` axis
(``nn.vmap`` over :class:`MLP`): XLA evaluates every layer of all members as one batched
matmul, so the twin critics cost one call per layer, not two.

Initialisation follows torch's ``nn.Linear`` default, kernel and bias uniform in
``±1/sqrt(fan_in)``, rather than flax's lecun-normal kernel with zero bias. The two differ by
a factor sqrt(3) in the kernel's scale and in whether biases start at zero; neither is known
to learn better for SAC on MuJoCo (SB3, CleanRL and this repo's torch learner use the torch
default; SBX and CleanRL's JAX port the flax one), and one seed each on Hopper-v5 (2x64,
40k steps, deterministic return over 5 episodes) gave 268 for the torch default and 226 for
lecun/zero: no evidence either way. We keep the torch default so that the JAX port starts
from the same distribution as the torch SAC whose learning curves are in
``docs/experiments/torch-learner.md``: a difference between the two is then the port's, not
the init's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


def torch_uniform_init(fan_in: int) -> nn.initializers.Initializer:
    """``U(-1/sqrt(fan_in), 1/sqrt(fan_in))``: torch ``nn.Linear``'s kernel and bias init."""
    bound = 1.0 / float(fan_in) ** 0.5

    def init(key: jax.Array, shape: Sequence[int], dtype: jnp.dtype = jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init  # type: ignore[return-value]


class Dense(nn.Module):
    """Affine layer ``[..., in] -> [..., features]`` with torch's default initialisation.

    flax's ``nn.Dense`` hands its bias initialiser only the bias shape, so it cannot draw a
    bias scaled by ``fan_in``; this layer can.
    """

    features: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        fan_in = x.shape[-1]
        init = torch_uniform_init(fan_in)
        kernel = self.param("kernel", init, (fan_in, self.features))
        bias = self.param("bias", init, (self.features,))
        return x @ kernel + bias


class MLP(nn.Module):
    """ReLU MLP: ``x`` ``[..., in]`` -> ``[..., out_dim]`` (no activation on the output)."""

    hidden: Sequence[int]
    """Hidden layer sizes."""
    out_dim: int
    """Output size."""

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for size in self.hidden:
            x = nn.relu(Dense(size)(x))
        return Dense(self.out_dim)(x)


class EnsembleMLP(nn.Module):
    """``n`` independent ReLU MLPs of one shape, evaluated in one pass.

    Input ``[B, in]`` (one batch shared by every member, as SAC's twin critics see it) or
    ``[n, B, in]`` (a batch per member, as a bootstrapped reward ensemble sees it); output
    ``[n, B, out_dim]``. Parameters carry a leading ``[n]`` axis, each member drawn
    independently.
    """

    n: int
    """Number of members."""
    hidden: Sequence[int]
    """Hidden layer sizes of each member."""
    out_dim: int
    """Output size of each member."""

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        members = nn.vmap(
            MLP,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None if x.ndim == 2 else 0,
            out_axes=0,
            axis_size=self.n,
        )
        return members(tuple(self.hidden), self.out_dim, name="members")(x)


class BatchRenorm(nn.Module):
    """Batch renormalisation (Ioffe 2017) over the batch axis of ``x`` ``[B, F]``.

    In training (``train=True``) a batch is normalised by its own statistics, corrected toward
    the running ones by ``r`` (clipped to ``[1/r_max, r_max]``) and ``d`` (to ``±d_max``) once
    ``warmup`` training calls have passed, and the running mean and variance move by
    ``1 - momentum``. Before then it is plain batch normalisation. Outside training the
    running statistics normalise. CrossQ's critics (Bhatt et al. 2024) use it so that their
    joint batch of (s, a) and (s', a') rows is normalised with statistics of both.
    The running statistics live in the ``batch_stats`` collection.
    """

    momentum: float = 0.99
    epsilon: float = 1e-3
    warmup: int = 100_000
    r_max: float = 3.0
    d_max: float = 5.0

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        features = x.shape[-1]
        mean = self.variable("batch_stats", "mean", jnp.zeros, (features,), jnp.float32)
        var = self.variable("batch_stats", "var", jnp.ones, (features,), jnp.float32)
        steps = self.variable("batch_stats", "steps", jnp.zeros, (), jnp.int32)
        scale = self.param("scale", nn.initializers.ones, (features,))
        bias = self.param("bias", nn.initializers.zeros, (features,))
        if train and not self.is_initializing():
            batch_mean, batch_var = x.mean(0), x.var(0)
            batch_std = jnp.sqrt(batch_var + self.epsilon)
            running_std = jnp.sqrt(var.value + self.epsilon)
            r = jax.lax.stop_gradient(jnp.clip(batch_std / running_std, 1 / self.r_max, self.r_max))
            d = jax.lax.stop_gradient(
                jnp.clip((batch_mean - mean.value) / running_std, -self.d_max, self.d_max)
            )
            warm = steps.value >= self.warmup
            normed = (x - batch_mean) / batch_std
            normed = jnp.where(warm, normed * r + d, normed)
            mean.value = self.momentum * mean.value + (1 - self.momentum) * batch_mean
            var.value = self.momentum * var.value + (1 - self.momentum) * batch_var
            steps.value = steps.value + 1
        else:
            normed = (x - mean.value) / jnp.sqrt(var.value + self.epsilon)
        return normed * scale + bias


class RenormMLP(nn.Module):
    """CrossQ's critic body: batch renorm of the input, then Dense, ReLU, batch renorm for
    each hidden layer, then a Dense output. ``x`` ``[B, in]`` -> ``[B, out_dim]``."""

    hidden: Sequence[int]
    out_dim: int
    warmup: int = 100_000

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        x = BatchRenorm(warmup=self.warmup)(x, train)
        for size in self.hidden:
            x = BatchRenorm(warmup=self.warmup)(nn.relu(Dense(size)(x)), train)
        return Dense(self.out_dim)(x)


class EnsembleRenormMLP(nn.Module):
    """``n`` independent :class:`RenormMLP` s on one shared batch ``[B, in]`` ->
    ``[n, B, out_dim]``; each member keeps its own running statistics."""

    n: int
    hidden: Sequence[int]
    out_dim: int
    warmup: int = 100_000

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        members = nn.vmap(
            RenormMLP,
            variable_axes={"params": 0, "batch_stats": 0},
            split_rngs={"params": True},
            in_axes=(None, None),
            out_axes=0,
            axis_size=self.n,
        )
        return members(tuple(self.hidden), self.out_dim, self.warmup, name="members")(x, train)


Params = Any
"""A flax parameter pytree (``{"params": ...}``)."""
Metrics = dict[str, jax.Array]
"""Scalar (0-d) metrics of an update, still on the device: read them when logging only."""


LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
"""Soft bounds of the pre-tanh Gaussian's log-std (as CleanRL and the torch learner)."""


class Actor(nn.Module):
    """Trunk of the tanh-squashed diagonal Gaussian policy: obs ``[B, O]`` -> mean, log-std.

    Both outputs are ``[B, A]`` and belong to the Gaussian *before* the tanh; the squashing
    and the rescaling to the action box happen in :func:`sample_action` and friends.
    """

    hidden: tuple[int, ...]
    act_dim: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean, log_std = jnp.split(MLP(self.hidden, 2 * self.act_dim)(obs), 2, axis=-1)
        # Soft clamp (as CleanRL): keeps gradients alive at the bounds.
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(log_std) + 1.0)
        return mean, log_std
