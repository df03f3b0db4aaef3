"""The reward model's pure functions (paper eqs. 4-6): the losses, the ensemble's forward
passes (per step, per segment, the absorbing state), the jitted reward and relabelling, and
:class:`RewardSpec`, the constant the fit is compiled for (its loss is eq. 5 with SURF's crops
and pseudo-labels). :class:`gapref.preference.reward_model.RewardModel` holds the state and calls
these; a test can call each alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from gapref.preference.fit import (
    LEAST_PAIRS,
    PairData,
    Params,
    bucket,
    init_torch_uniform,
    pad_rows,
)
from gapref.rl.nets import EnsembleMLP

RELABEL_CHUNK = 16_384
"""Transitions per chunk of a relabelling: bounds the hidden activations of a 1e6-row buffer
to ``[n, RELABEL_CHUNK, hidden]`` at a time."""


def bradley_terry_loss(
    returns1: jax.Array,
    returns2: jax.Array,
    p: jax.Array,
    weight: jax.Array | None = None,
    mask: jax.Array | None = None,
    noise: float = 0.0,
) -> jax.Array:
    """Eq. 5: −[p log P̂(τ1 ≻ τ2) + (1 − p) log P̂(τ2 ≻ τ1)], averaged over all entries.

    ``returns*`` are ``[..., N]`` predicted segment returns, ``p`` ``[N]`` labels (soft labels
    from the discriminator make this eq. 6's L_g), ``weight`` ``[N]`` optional per-pair weights
    (they scale each term; the mean still divides by the number of terms, as torch's weighted
    BCE does). ``p``, ``weight`` and ``mask`` broadcast against ``returns1``; ``mask`` (1.0
    real, 0.0 padding) drops padded entries from the mean.

    ``noise`` ε: the share of answers assumed given at random, as Christiano et al. (2017)
    assume of their contractors (ε = 0.1): P̂ = (1 − ε) σ(x) + ε/2 with x = R̂1 − R̂2, so a
    label that contradicts a confident r̂ costs at most −log(ε/2) instead of growing without
    bound, and a few slips cannot drag r̂ far. A static constant (0: plain eq. 5).
    """
    logits = returns1 - returns2
    target = jnp.broadcast_to(p, logits.shape)
    if noise > 0.0:
        floor, keep = math.log(noise / 2.0), math.log1p(-noise)
        log_first = jnp.logaddexp(keep + jax.nn.log_sigmoid(logits), floor)
        log_second = jnp.logaddexp(keep + jax.nn.log_sigmoid(-logits), floor)
        ce = -(target * log_first + (1.0 - target) * log_second)
    else:
        # -[p log σ(x) + (1-p) log σ(-x)], the stable form.
        ce = optax.sigmoid_binary_cross_entropy(logits, target)
    if weight is not None:
        ce = ce * weight
    if mask is None:
        return ce.mean()
    mask = jnp.broadcast_to(mask, logits.shape)
    return (ce * mask).sum() / jnp.maximum(mask.sum(), 1.0)


def ensemble_of(params: Params) -> EnsembleMLP:
    """The :class:`EnsembleMLP` whose parameters ``params`` are (sizes read off their shapes).

    Lets :func:`reward_fn` take the parameters alone: under jit the shapes are static, so this
    costs nothing at run time.
    """
    layers = params["params"]["members"]
    kernels = [layers[f"Dense_{i}"]["kernel"] for i in range(len(layers))]
    return EnsembleMLP(
        n=kernels[0].shape[0],
        hidden=tuple(int(k.shape[-1]) for k in kernels[:-1]),
        out_dim=int(kernels[-1].shape[-1]),
    )


def standardised(params: Params, x: jax.Array) -> jax.Array:
    """Inputs ``x`` ``[..., D]`` as the members read them: standardised by the fit's
    (reward_model.input_scale) shift and scale of the first D input columns, constants of
    the fit, never learned; unchanged without input standardisation."""
    if "input_shift" not in params:
        return x
    d = x.shape[-1]
    shift = jax.lax.stop_gradient(params["input_shift"][:d])
    return (x - shift) * jax.lax.stop_gradient(params["input_inv_scale"][:d])


def member_rewards_fn(params: Params, x: jax.Array) -> jax.Array:
    """Raw per-member rewards ``[n, B]`` for state-actions ``x`` ``[B, O + A]`` (one batch
    for all members) or ``[n, B, O + A]`` (a batch per member)."""
    x = standardised(params, x)
    out = cast(jax.Array, ensemble_of(params).apply({"params": params["params"]}, x))
    return out[..., 0]


def absorbing_steps(x: jax.Array, act_dim: int) -> jax.Array:
    """Which steps of segments ``x`` ``[..., H, O + A]`` are the padding of a fall: ``[..., H]``
    bool.

    A segment that reaches a termination is padded by holding the fallen state with the zero
    action (:meth:`gapref.data.replay.ReplayBuffer.sample_segments`); those steps are the
    suffix whose action is exactly zero and whose whole row equals the last one. A continuous
    policy never takes an exactly-zero action, so a segment that did not fall has none."""
    same = jnp.all(x == x[..., -1:, :], -1) & jnp.all(x[..., x.shape[-1] - act_dim :] == 0.0, -1)
    return jnp.flip(jnp.cumprod(jnp.flip(same, -1), -1), -1).astype(bool)


def segment_step_rewards_fn(params: Params, x: jax.Array, act_dim: int = 0) -> jax.Array:
    """Per-member, per-step rewards: segments ``x`` ``[N, H, O + A]`` (one batch for all
    members) or ``[n, N, H, O + A]`` (a batch per member) -> ``[n, N, H]``.

    With ``act_dim`` (the trailing action columns of ``x``), the padding steps of a fall
    (:func:`absorbing_steps`) get the absorbing state's own reward, one learned scalar per
    member (``params["absorbing"]``), rather than the network's reading of the fallen
    state's features: a hopper falling forward moves fast, and speed is what r̂ learns to
    like (DESIGN.md: termination is an absorbing state)."""
    *lead, h, d = x.shape
    r = member_rewards_fn(params, x.reshape(*lead[:-1], lead[-1] * h, d))  # [n, N * H]
    r = r.reshape(r.shape[0], lead[-1], h)
    if act_dim and "absorbing" in params:
        r = jnp.where(absorbing_steps(x, act_dim), params["absorbing"][:, None, None], r)
    return r


def segment_returns_fn(params: Params, x: jax.Array, act_dim: int = 0) -> jax.Array:
    """Per-member predicted returns: segments ``x`` ``[N, H, O + A]`` or ``[n, N, H, O + A]``
    -> ``[n, N]`` (``act_dim``: see :func:`segment_step_rewards_fn`)."""
    return segment_step_rewards_fn(params, x, act_dim).sum(-1)


def crop_masks(key: jax.Array, shape: tuple[int, int], h: int, crop_min: float) -> jax.Array:
    """SURF's temporal cropping as 0/1 masks ``[2, n, B, H]``: for each of ``[n, B]`` pairs one
    window length L in [ceil(crop_min H), H], and for each of its two segments its own start
    in [0, H − L]."""
    shortest = min(h, max(1, math.ceil(crop_min * h)))
    length_key, start_key = jax.random.split(key)
    length = jax.random.randint(length_key, shape, shortest, h + 1)  # [n, B]
    start = jax.random.randint(start_key, (2, *shape), 0, h - length + 1)  # [2, n, B]
    t = jnp.arange(h)
    return ((t >= start[..., None]) & (t < (start + length)[..., None])).astype(jnp.float32)


class Exploration(NamedTuple):
    """RUNE's exploration term (Liang et al. 2022) as the learner's reward adds it: ``beta``
    times the members' spread, each member first standardised by its own ``shift`` and
    ``scale`` ``[n]`` over the buffer (a Bradley-Terry member's offset and scale are its own,
    and would count as disagreement), less the spread's mean there (``spread_mean``), so that
    the bonus moves no reward's mean: on an env that ends at a fall, a bonus above 0 on
    average would pay the policy for standing still."""

    beta: jax.Array
    shift: jax.Array
    scale: jax.Array
    spread_mean: jax.Array


def normalised_reward(
    params: Params,
    mean: jax.Array | float,
    std: jax.Array | float,
    x: jax.Array,
    explore: Exploration | None = None,
) -> jax.Array:
    """(ensemble-mean r̂ − mean) / std, plus RUNE's term where ``explore`` is given."""
    members = member_rewards_fn(params, x)
    reward = (members.mean(0) - mean) / std
    if explore is None:
        return reward
    z = (members - explore.shift[:, None]) / explore.scale[:, None]
    return reward + explore.beta * (z.std(0) - explore.spread_mean)


@jax.jit
def reward_fn(
    params: Params,
    mean: jax.Array | float,
    std: jax.Array | float,
    obs: jax.Array,
    act: jax.Array,
    explore: Exploration | None = None,
) -> jax.Array:
    """The learner's reward ``[B]``: (ensemble-mean r̂(obs, act) − mean) / std (plus RUNE's
    ``explore`` term), for obs ``[B, O]`` and act ``[B, A]``; ``(params, mean, std)`` from
    :meth:`RewardModel.reward_params`.
    """
    return normalised_reward(params, mean, std, jnp.concatenate([obs, act], -1), explore)


@partial(jax.jit, static_argnames=("chunk",))
def relabel_fn(
    params: Params,
    mean: jax.Array | float,
    std: jax.Array | float,
    obs: jax.Array,
    act: jax.Array,
    explore: Exploration | None = None,
    chunk: int = RELABEL_CHUNK,
) -> jax.Array:
    """:func:`reward_fn` over ``[C, O]``, ``[C, A]`` rows, ``chunk`` rows at a time (lax.map
    over whole chunks, then the remainder), so that a 1e6-row buffer never holds all its hidden
    activations at once. Returns ``[C]``."""
    whole, rest = divmod(obs.shape[0], chunk)
    parts = []
    if whole:
        # Each step of the map is one [chunk, ·] batch: lax.map's own batch_size would vmap a
        # per-row function instead, measured 2x slower (2x64) and 1.7x (2x256) on 1e6 rows.
        chunks = (
            obs[: whole * chunk].reshape(whole, chunk, -1),
            act[: whole * chunk].reshape(whole, chunk, -1),
        )
        mapped = jax.lax.map(lambda oa: reward_fn(params, mean, std, *oa, explore), chunks)
        parts.append(mapped.reshape(-1))
    if rest:
        tail = obs[whole * chunk :], act[whole * chunk :]
        parts.append(reward_fn(params, mean, std, *tail, explore))
    return jnp.concatenate(parts) if parts else jnp.zeros((0,), jnp.float32)


@partial(jax.jit, static_argnames=("act_dim",))
def segment_returns_chunk(params: Params, x: jax.Array, act_dim: int) -> jax.Array:
    return segment_returns_fn(params, x, act_dim)


@jax.jit
def member_rewards_chunk(params: Params, x: jax.Array) -> jax.Array:
    return member_rewards_fn(params, x)


reward_chunk = jax.jit(normalised_reward)


@dataclass(frozen=True)
class RewardSpec:
    """What jit treats as a constant: sizes, the learning rate and SURF's settings (hashable).
    It is also the :class:`gapref.preference.fit.Objective` of the fit."""

    in_dim: int
    ensemble_size: int
    hidden: tuple[int, ...]
    lr: float
    act_dim: int = 0
    """Trailing action columns of a step (0: no absorbing-state reward)."""
    crop_min: float = 1.0
    pseudo_threshold: float | None = None
    pseudo_weight: float = 1.0
    unlabeled_ratio: int = 4
    label_noise: float = 0.0
    """ε of :func:`bradley_terry_loss` on the labeled pairs."""
    input_norm: bool = False
    """Whether the parameters carry an input standardisation (``input_shift``,
    ``input_inv_scale``), which :func:`member_rewards_fn` applies."""

    @property
    def net(self) -> EnsembleMLP:
        return EnsembleMLP(self.ensemble_size, self.hidden, 1)

    def optimizer(self) -> optax.GradientTransformation:
        return optax.adam(self.lr)

    def loss(
        self, params: Params, data: PairData, idx: jax.Array, mask: jax.Array, key: jax.Array
    ) -> jax.Array:
        """Eq. 5 for each member on its own minibatch ``idx`` ``[n, B]``, summed over members.

        ``data.w`` carries the weight of L_g (eq. 6) on the discriminator's labels. With
        SURF's settings, ``key`` draws the temporal crops and the unlabeled minibatch
        (``data`` is then :class:`SemiSupervisedPairs`).
        """
        labeled = data.labeled if isinstance(data, SemiSupervisedPairs) else data
        crop_key, unlabeled_key = jax.random.split(key)
        x1, x2 = labeled.x1[idx], labeled.x2[idx]  # [n, B, H, D]
        if self.crop_min >= 1.0:
            both = jnp.concatenate([x1, x2], axis=1)  # one pass: [n, 2B, H, D]
            r1, r2 = jnp.split(segment_returns_fn(params, both, self.act_dim), 2, axis=1)
        else:
            r1, r2 = self._cropped_returns(params, x1, x2, crop_key)
        # A sum of per-member means: each member's gradient is its own eq. 5.
        loss = bradley_terry_loss(
            r1, r2, labeled.p[idx], labeled.w[idx], mask, noise=self.label_noise
        )
        if isinstance(data, SemiSupervisedPairs):
            loss = loss + self.pseudo_weight * self._pseudo_label_loss(
                params, data, idx.shape[-1] * self.unlabeled_ratio, unlabeled_key
            )
        return self.ensemble_size * loss

    def _cropped_returns(
        self, params: Params, x1: jax.Array, x2: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        n, b, h, _ = x1.shape
        steps = segment_step_rewards_fn(params, jnp.concatenate([x1, x2], axis=1), self.act_dim)
        masks = crop_masks(key, (n, b), h, self.crop_min)  # [2, n, B, H]
        s1, s2 = jnp.split(steps, 2, axis=1)
        return (s1 * masks[0]).sum(-1), (s2 * masks[1]).sum(-1)

    def _pseudo_label_loss(
        self, params: Params, data: SemiSupervisedPairs, size: int, key: jax.Array
    ) -> jax.Array:
        """SURF: each member labels ``size`` unlabeled pairs of its own with its own confident
        predictions (no gradient through the label), then fits them (cropped, if cropping is
        on). The mean runs over all ``size`` pairs, confident or not (FixMatch's)."""
        draw_key, crop_key = jax.random.split(key)
        n = self.ensemble_size
        uidx = jax.random.randint(draw_key, (n, size), 0, jnp.maximum(data.count, 1))
        u1, u2 = data.x1[uidx], data.x2[uidx]  # [n, U, H, D]
        both = jnp.concatenate([u1, u2], axis=1)
        whole = jnp.split(segment_returns_fn(params, both, self.act_dim), 2, 1)
        p_hat = jax.lax.stop_gradient(jax.nn.sigmoid(whole[0] - whole[1]))  # [n, U]
        assert self.pseudo_threshold is not None
        confident = (jnp.maximum(p_hat, 1.0 - p_hat) >= self.pseudo_threshold).astype(jnp.float32)
        pseudo = (p_hat > 0.5).astype(jnp.float32)
        if self.crop_min >= 1.0:
            r1, r2 = whole
        else:
            r1, r2 = self._cropped_returns(params, u1, u2, crop_key)
        ce = optax.sigmoid_binary_cross_entropy(r1 - r2, pseudo)
        return (ce * confident).mean() * (data.count > 0)

    def watch_loss(
        self, params: Params, data: PairData, idx: jax.Array, mask: jax.Array
    ) -> jax.Array:
        """Eq. 5 over every member and the watched pairs ``idx`` ``[W]`` (whole segments,
        labeled pairs only)."""
        if isinstance(data, SemiSupervisedPairs):
            data = data.labeled
        r1 = segment_returns_fn(params, data.x1[idx], self.act_dim)  # [n, W]
        r2 = segment_returns_fn(params, data.x2[idx], self.act_dim)
        return bradley_terry_loss(r1, r2, data.p[idx], data.w[idx], mask, noise=self.label_noise)


@struct.dataclass
class SemiSupervisedPairs:
    """SURF's fit data: the labeled pairs and a pool of unlabeled pairs from the buffer.

    x1, x2 ``[U, H, O + A]`` (padded to a bucket; ``count`` 0-d int32 real rows)."""

    labeled: PairData
    x1: jax.Array
    x2: jax.Array
    count: jax.Array


@partial(jax.jit, static_argnums=(0,))
def init_params(spec: RewardSpec, key: jax.Array) -> tuple[Params, optax.OptState]:
    """Fresh members (torch's init, as :class:`EnsembleMLP`'s), each member's absorbing-state
    reward 0, and zero Adam moments."""
    params = init_torch_uniform(spec.net, key, jnp.zeros((1, spec.in_dim), jnp.float32))
    params = {**params, "absorbing": jnp.zeros((spec.ensemble_size,), jnp.float32)}
    if spec.input_norm:
        params |= {
            "input_shift": jnp.zeros((spec.in_dim,), jnp.float32),
            "input_inv_scale": jnp.ones((spec.in_dim,), jnp.float32),
        }
    return params, spec.optimizer().init(params)


def semi_supervised(
    labeled: PairData,
    unlabeled: tuple[np.ndarray, np.ndarray] | None,
    in_dim: int,
    length: int,
) -> SemiSupervisedPairs:
    """The labeled pairs beside the unlabeled pool, padded to a bucket (empty: no pool)."""
    if unlabeled is None:
        x1 = x2 = np.zeros((0, length, in_dim), np.float32)
    else:
        x1, x2 = (np.asarray(x, np.float32) for x in unlabeled)
    if x1.shape != x2.shape or x1.shape[1:] != (length, in_dim):
        raise ValueError(
            f"unlabeled pairs need two [U, {length}, {in_dim}] arrays (got {x1.shape} and "
            f"{x2.shape})"
        )
    rows = bucket(len(x1), LEAST_PAIRS)
    return SemiSupervisedPairs(
        labeled=labeled,
        x1=jnp.asarray(pad_rows(x1, rows)),
        x2=jnp.asarray(pad_rows(x2, rows)),
        count=jnp.asarray(len(x1), jnp.int32),
    )
