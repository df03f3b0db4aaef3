"""The reward model r̂(s, a) in JAX: an ensemble of MLPs fitted to preferences (paper eqs. 4-5).

A segment's predicted return is the sum of r̂ over its steps; the Bradley-Terry model turns two
returns into a preference probability, P(τ1 ≻ τ2) = σ(R̂1 − R̂2) (eq. 4), and the loss is the
cross-entropy against the label p (eq. 5). Each member sees its own shuffle of the labels, so
the ensemble's disagreement measures what the labels leave open. Rewards given to the learner
are the ensemble mean, normalised to zero mean and unit standard deviation over the replay
buffer (the paper's reward normalisation).

The port of gapref 0.1's torch reward model: same maths, same fit (the shared
:mod:`gapref.learn.fit` loop), numpy at the boundary. :func:`reward_fn` is the learner's reward
as a pure function of (params, mean, std), so the trainer can relabel a device-held replay
buffer without leaving JAX (:meth:`RewardModel.relabel`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from functools import partial
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from gapref.learn.fit import (
    LEAST_PAIRS,
    PairData,
    Params,
    bucket,
    fit_early_stopped,
    init_torch_uniform,
    pad_rows,
    restore,
    sigmoid,
    to_numpy,
)
from gapref.learn.nets import EnsembleMLP
from gapref.metrics import VAL_ACCURACY
from gapref.types import LabeledPairs, Segment, oracle_agreement

RELABEL_CHUNK = 16_384
"""Transitions per chunk of :meth:`RewardModel.relabel`: bounds the hidden activations of a
1e6-row buffer to ``[n, RELABEL_CHUNK, hidden]`` at a time."""
SEGMENT_CHUNK = 256
"""Segments per chunk when predicting segment returns (padding below it goes by buckets)."""


@dataclass(frozen=True)
class RewardModelConfig:
    """The reward model's sizes, optimiser and fit schedule (defaults: the torch model's)."""

    ensemble_size: int = 3
    """Members of the ensemble, each an MLP r̂_i(s, a) fitted on its own shuffle of the labels."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of each member."""
    lr: float = 3e-4
    """Adam learning rate."""
    max_epochs: int = 100
    """Most epochs of one fit."""
    batch_size: int = 64
    """Labeled pairs per minibatch (per member)."""
    val_fraction: float = 0.1
    """Share of the labels held out to early-stop on (none below 10 labels: all are trained on
    and the training loss is watched)."""
    patience: int = 10
    """A fit stops after this many epochs without a lower held-out loss."""
    crop_min: float = 1.0
    """SURF's temporal cropping: each minibatch pair is compared on windows of one random
    length in [crop_min x H, H], each segment's window at a random start (1.0: whole
    segments)."""
    pseudo_threshold: float | None = None
    """SURF's pseudo-labels: a member labels an unlabeled pair itself when its P̂ is at least
    this sure either way (None: off)."""
    pseudo_weight: float = 1.0
    """Weight of the pseudo-labeled cross-entropy beside the labeled one (SURF's λ)."""
    unlabeled_ratio: int = 4
    """Unlabeled pairs per labeled pair in a minibatch (SURF's μ)."""


def bradley_terry_loss(
    returns1: jax.Array,
    returns2: jax.Array,
    p: jax.Array,
    weight: jax.Array | None = None,
    mask: jax.Array | None = None,
) -> jax.Array:
    """Eq. 5: −[p log P̂(τ1 ≻ τ2) + (1 − p) log P̂(τ2 ≻ τ1)], averaged over all entries.

    ``returns*`` are ``[..., N]`` predicted segment returns, ``p`` ``[N]`` labels (soft labels
    from the discriminator make this eq. 6's L_g), ``weight`` ``[N]`` optional per-pair weights
    (they scale each term; the mean still divides by the number of terms, as torch's weighted
    BCE does). ``p``, ``weight`` and ``mask`` broadcast against ``returns1``; ``mask`` (1.0
    real, 0.0 padding) drops padded entries from the mean.
    """
    logits = returns1 - returns2
    # -[p log σ(x) + (1-p) log σ(-x)], the stable form.
    ce = optax.sigmoid_binary_cross_entropy(logits, jnp.broadcast_to(p, logits.shape))
    if weight is not None:
        ce = ce * weight
    if mask is None:
        return ce.mean()
    mask = jnp.broadcast_to(mask, logits.shape)
    return (ce * mask).sum() / jnp.maximum(mask.sum(), 1.0)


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


@dataclass(frozen=True)
class FitResult:
    """What one reward fit did."""

    loss: float
    train_accuracy: float
    val_accuracy: float
    epochs: int
    num_labels: int

    def metrics(self) -> dict[str, float]:
        return {
            "reward/loss": self.loss,
            "reward/train_accuracy": self.train_accuracy,
            VAL_ACCURACY: self.val_accuracy,
            "reward/epochs": float(self.epochs),
            "reward/num_labels": float(self.num_labels),
        }


# --- The pure functions -------------------------------------------------------------------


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


def member_rewards_fn(params: Params, x: jax.Array) -> jax.Array:
    """Raw per-member rewards ``[n, B]`` for state-actions ``x`` ``[B, O + A]`` (one batch
    for all members) or ``[n, B, O + A]`` (a batch per member)."""
    out = cast(jax.Array, ensemble_of(params).apply({"params": params["params"]}, x))
    return out[..., 0]


def absorbing_steps(x: jax.Array, act_dim: int) -> jax.Array:
    """Which steps of segments ``x`` ``[..., H, O + A]`` are the padding of a fall: ``[..., H]``
    bool.

    A segment that reaches a termination is padded by holding the fallen state with the zero
    action (:meth:`gapref.replay.ReplayBuffer._segment`); those steps are the suffix whose
    action is exactly zero and whose whole row equals the last one. A continuous policy never
    takes an exactly-zero action, so a segment that did not fall has none."""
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


def _normalised_reward(
    params: Params, mean: jax.Array | float, std: jax.Array | float, x: jax.Array
) -> jax.Array:
    return (member_rewards_fn(params, x).mean(0) - mean) / std


@jax.jit
def reward_fn(
    params: Params, mean: jax.Array | float, std: jax.Array | float, obs: jax.Array, act: jax.Array
) -> jax.Array:
    """The learner's reward ``[B]``: (ensemble-mean r̂(obs, act) − mean) / std, for obs
    ``[B, O]`` and act ``[B, A]``; ``(params, mean, std)`` from :meth:`RewardModel.reward_params`.
    """
    return _normalised_reward(params, mean, std, jnp.concatenate([obs, act], -1))


@partial(jax.jit, static_argnames=("chunk",))
def relabel_fn(
    params: Params,
    mean: jax.Array | float,
    std: jax.Array | float,
    obs: jax.Array,
    act: jax.Array,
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
        mapped = jax.lax.map(lambda oa: reward_fn(params, mean, std, *oa), chunks)
        parts.append(mapped.reshape(-1))
    if rest:
        parts.append(reward_fn(params, mean, std, obs[whole * chunk :], act[whole * chunk :]))
    return jnp.concatenate(parts) if parts else jnp.zeros((0,), jnp.float32)


@partial(jax.jit, static_argnames=("act_dim",))
def _segment_returns_chunk(params: Params, x: jax.Array, act_dim: int) -> jax.Array:
    return segment_returns_fn(params, x, act_dim)


@jax.jit
def _member_rewards_chunk(params: Params, x: jax.Array) -> jax.Array:
    return member_rewards_fn(params, x)


_reward_chunk = jax.jit(_normalised_reward)


@dataclass(frozen=True)
class RewardSpec:
    """What jit treats as a constant: sizes, the learning rate and SURF's settings (hashable).
    It is also the :class:`gapref.learn.fit.Objective` of the fit."""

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
        loss = bradley_terry_loss(r1, r2, labeled.p[idx], labeled.w[idx], mask)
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
        return bradley_terry_loss(r1, r2, data.p[idx], data.w[idx], mask)


@struct.dataclass
class SemiSupervisedPairs:
    """SURF's fit data: the labeled pairs and a pool of unlabeled pairs from the buffer.

    x1, x2 ``[U, H, O + A]`` (padded to a bucket; ``count`` 0-d int32 real rows)."""

    labeled: PairData
    x1: jax.Array
    x2: jax.Array
    count: jax.Array


@partial(jax.jit, static_argnums=(0,))
def _init(spec: RewardSpec, key: jax.Array) -> tuple[Params, optax.OptState]:
    """Fresh members (torch's init, as :class:`EnsembleMLP`'s), each member's absorbing-state
    reward 0, and zero Adam moments."""
    params = init_torch_uniform(spec.net, key, jnp.zeros((1, spec.in_dim), jnp.float32))
    params = {**params, "absorbing": jnp.zeros((spec.ensemble_size,), jnp.float32)}
    return params, spec.optimizer().init(params)


# --- The model ------------------------------------------------------------------------------


class RewardModel:
    """Ensemble r̂(s, a) with Bradley-Terry training and buffer-wide normalisation.

    Build it from a :class:`RewardModelConfig` (``config=``) or from the torch model's
    positional arguments; an argument given overrides the config's field. ``seed`` makes the
    JAX key of the members' initialisation; the fit's shuffles come from the ``rng`` it is
    given.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        ensemble_size: int | None = None,
        hidden: tuple[int, ...] | None = None,
        lr: float | None = None,
        seed: int = 0,
        *,
        config: RewardModelConfig | None = None,
    ) -> None:
        given: dict[str, Any] = {"ensemble_size": ensemble_size, "hidden": hidden, "lr": lr}
        config = replace(
            config or RewardModelConfig(), **{k: v for k, v in given.items() if v is not None}
        )
        self.config = replace(config, hidden=tuple(config.hidden))
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self._spec = RewardSpec(
            self.obs_dim + self.act_dim,
            config.ensemble_size,
            tuple(config.hidden),
            config.lr,
            act_dim=self.act_dim,
            crop_min=config.crop_min,
            pseudo_threshold=config.pseudo_threshold,
            pseudo_weight=config.pseudo_weight,
            unlabeled_ratio=config.unlabeled_ratio,
        )
        self.params, self.opt_state = _init(self._spec, jax.random.key(seed))
        self.mean, self.std = 0.0, 1.0
        self.fitted = False

    @property
    def ensemble_size(self) -> int:
        return self.config.ensemble_size

    # --- predictions -------------------------------------------------------------------
    def member_rewards(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """Raw per-member rewards ``[n, B]`` for ``obs`` ``[B, O]``, ``act`` ``[B, A]``."""
        x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).astype(np.float32)
        return _chunked(lambda c: _member_rewards_chunk(self.params, c), x, RELABEL_CHUNK)

    def segment_returns(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """Per-member predicted returns ``[n, N]`` of segments ``[N, H, O]``, ``[N, H, A]``."""
        x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).astype(np.float32)
        return _chunked(
            lambda c: _segment_returns_chunk(self.params, c, self.act_dim), x, SEGMENT_CHUNK
        )

    def reward(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """The learner's reward ``[B]`` float32: normalised ensemble mean (0 before the first
        fit), for ``obs`` ``[B, O]``, ``act`` ``[B, A]``."""
        if not self.fitted:
            return np.zeros(np.shape(obs)[0], np.float32)
        x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).astype(np.float32)
        params, mean, std = self.reward_params()
        return _chunked(lambda c: _reward_chunk(params, mean, std, c)[None], x, RELABEL_CHUNK)[0]

    def absorbing_reward(self) -> float:
        """The learner's reward of the absorbing state a fall leads into: the ensemble mean of
        the members' learned scalar, normalised as :meth:`reward` is (0 before the first
        fit)."""
        if not self.fitted:
            return 0.0
        return (float(np.mean(np.asarray(self.params["absorbing"]))) - self.mean) / self.std

    def reward_params(self) -> tuple[Params, jax.Array, jax.Array]:
        """``(params, mean, std)`` for :func:`reward_fn` / :func:`relabel_fn`.

        Before the first fit the parameters are all zeros (so r̂ is exactly 0, as
        :meth:`reward` says), with the same shapes as after it: a jitted caller compiles once.
        """
        params = self.params if self.fitted else jax.tree.map(jnp.zeros_like, self.params)
        return params, jnp.float32(self.mean), jnp.float32(self.std)

    def relabel(self, obs: jax.Array, act: jax.Array, chunk: int = RELABEL_CHUNK) -> jax.Array:
        """The learner's reward ``[C]`` of device-held rows ``obs`` ``[C, O]``, ``act``
        ``[C, A]``: one jitted call, ``chunk`` rows at a time inside."""
        return relabel_fn(*self.reward_params(), obs, act, chunk=chunk)

    def pair_probabilities(self, pairs: list[tuple[Segment, Segment]]) -> np.ndarray:
        """Per-member P̂(first ≻ second) ``[n, N]`` for segment pairs (eq. 4)."""
        r1 = self.segment_returns(_stack(pairs, 0, "obs"), _stack(pairs, 0, "act"))
        r2 = self.segment_returns(_stack(pairs, 1, "obs"), _stack(pairs, 1, "act"))
        return sigmoid(r1 - r2).astype(np.float32)

    # --- training ----------------------------------------------------------------------
    def fit(
        self,
        data: LabeledPairs,
        rng: np.random.Generator,
        max_epochs: int | None = None,
        batch_size: int | None = None,
        val_fraction: float | None = None,
        patience: int | None = None,
        weights: np.ndarray | None = None,
        unlabeled: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> FitResult:
        """Fit eq. 5 on labeled pairs, early-stopped on a held-out share of them.

        ``weights`` ``[N]`` scales each pair's cross-entropy: the GAN-assisted methods give
        the discriminator's labels the weight of L_g (eq. 6) beside the person's L_a (eq. 5).
        ``unlabeled``: SURF's pool of unlabeled pairs, both segments' observations and
        actions side by side ``[U, H, O + A]`` each, used when the config's
        ``pseudo_threshold`` is set. Arguments left ``None`` take the config's values.

        Warm-starts from the previous fit (labels accumulate over rounds). Keeps the
        parameters of the epoch with the lowest held-out loss.
        """
        cfg = self.config
        n = len(data)
        if n == 0:
            raise ValueError("the reward model needs at least one labeled pair to fit")
        val_fraction = cfg.val_fraction if val_fraction is None else val_fraction
        order = rng.permutation(n)
        n_val = int(round(val_fraction * n)) if n >= 10 else 0
        val_idx, train_idx = order[:n_val], order[n_val:]
        labeled = PairData.from_labeled(data, weights)
        pairs: PairData | SemiSupervisedPairs = labeled
        key = jax.random.key(0)  # unused without SURF: the members have no dropout
        surf = cfg.crop_min < 1.0 or cfg.pseudo_threshold is not None
        if surf:
            key = jax.random.key(int(rng.integers(2**31)))  # crops and unlabeled draws
        if cfg.pseudo_threshold is not None:
            pairs = _semi_supervised(labeled, unlabeled, self._spec.in_dim, data.obs1.shape[1])
        outcome = fit_early_stopped(
            self._spec,
            self.params,
            self.opt_state,
            pairs,
            train_idx,
            val_idx if n_val else train_idx,
            rng,
            key,
            max_epochs=cfg.max_epochs if max_epochs is None else max_epochs,
            batch_size=cfg.batch_size if batch_size is None else batch_size,
            patience=cfg.patience if patience is None else patience,
            members=self.ensemble_size,
        )
        self.params, self.opt_state = outcome.params, outcome.opt_state
        # Held-out and training numbers from one pass over every (real) pair.
        r1 = self.segment_returns(data.obs1, data.act1)
        r2 = self.segment_returns(data.obs2, data.act2)
        p = np.asarray(data.p, np.float32)
        w = np.ones(n, np.float32) if weights is None else np.asarray(weights, np.float32)
        train_loss, train_acc = _evaluate(r1, r2, p, w, train_idx)
        _, val_acc = _evaluate(r1, r2, p, w, val_idx) if n_val else (train_loss, train_acc)
        self.fitted = True
        return FitResult(
            loss=train_loss,
            train_accuracy=train_acc,
            val_accuracy=val_acc,
            epochs=outcome.epochs,
            num_labels=n,
        )

    def update_normalisation(
        self, obs: np.ndarray | jax.Array, act: np.ndarray | jax.Array
    ) -> None:
        """Set the learner's reward scale from (a sample of) the buffer's transitions
        ``obs`` ``[B, O]``, ``act`` ``[B, A]`` (numpy, or device arrays as the buffer holds)."""
        if isinstance(obs, jax.Array):
            r = np.asarray(relabel_fn(self.params, 0.0, 1.0, obs, jnp.asarray(act)))
        else:
            r = self.member_rewards(np.asarray(obs), np.asarray(act)).mean(0)
        r = r.astype(np.float64)
        self.mean = float(r.mean())
        # torch's std is the unbiased one; kept so a checkpoint's scale means the same.
        std = float(r.std(ddof=1)) if r.size > 1 else 0.0
        self.std = std if std > 1e-8 else 1.0

    def oracle_accuracy(self, pairs: list[tuple[Segment, Segment]]) -> float:
        """Share of pairs (true-return ties left out) the ensemble mean orders as the oracle."""
        return oracle_agreement(pairs, self.pair_probabilities(pairs).mean(0) > 0.5)

    # --- checkpoints -------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Members, Adam moments and the reward scale as numpy arrays and Python values."""
        return {
            "params": to_numpy(self.params),
            "opt_state": to_numpy(self.opt_state),
            "mean": self.mean,
            "std": self.std,
            "fitted": self.fitted,
            "config": asdict(self.config),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave, into a reward model of the same sizes."""
        self.params, self.opt_state = restore(
            self.params,
            self.opt_state,
            state,
            f"reward model has other sizes than this one (obs {self.obs_dim} + act "
            f"{self.act_dim}, {self.ensemble_size} members of {self.config.hidden})",
        )
        self.mean, self.std = float(state["mean"]), float(state["std"])
        self.fitted = bool(state["fitted"])


# --- Helpers ------------------------------------------------------------------------------


def _semi_supervised(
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


def _stack(pairs: list[tuple[Segment, Segment]], which: int, key: str) -> np.ndarray:
    return np.stack([getattr(pair[which], key) for pair in pairs]).astype(np.float32)


def _chunked(fn: Callable[[jax.Array], jax.Array], x: np.ndarray, most: int) -> np.ndarray:
    """``fn`` over rows of ``x`` ``[N, ...]`` -> numpy ``[n, N]``, in chunks of ``most`` rows,
    each padded to a bucket: calls with any N reuse a few compiled shapes."""
    total = x.shape[0]
    outs = []
    for start in range(0, max(total, 1), most):
        chunk = np.asarray(x[start : start + most])
        rows = min(bucket(chunk.shape[0]), most)
        outs.append(np.asarray(fn(jnp.asarray(pad_rows(chunk, rows))))[:, : chunk.shape[0]])
    return np.concatenate(outs, axis=1)


def _evaluate(
    r1: np.ndarray, r2: np.ndarray, p: np.ndarray, w: np.ndarray, idx: np.ndarray
) -> tuple[float, float]:
    """Ensemble-mean eq. 5 and accuracy on labels ``idx`` (ties excluded from accuracy), from
    per-member returns ``r1``, ``r2`` ``[n, C]`` and labels ``p``, weights ``w`` ``[C]``."""
    if len(idx) == 0:
        return float("nan"), float("nan")
    d = (r1[:, idx] - r2[:, idx]).astype(np.float64)
    ce = np.logaddexp(0.0, d) - p[idx] * d  # -[p log σ(d) + (1-p) log σ(-d)]
    loss = float((ce * w[idx]).mean())
    decided = p[idx] != 0.5
    if not decided.any():
        return loss, float("nan")
    pred_first = d.mean(0) > 0
    return loss, float(np.mean((pred_first == (p[idx] > 0.5))[decided]))
