"""One early-stopped minibatch fit, shared by the reward model and the discriminator, and the
pieces both need around it: their labeled pairs on the device, padding to few shapes, and a
parameter initialisation that compiles fast.

Both preference models are fitted the same way (the torch code had the loop twice): split the
labels into a training and a held-out ("watch") share with the caller's
``np.random.Generator``; each epoch walk a fresh permutation of the training labels in
minibatches of ``batch_size`` (the last one smaller); after each epoch measure the loss on the
watched labels; keep the parameters of the epoch whose watched loss was lowest (an improvement
must beat the best by :data:`MIN_IMPROVEMENT`); stop once ``patience`` epochs in a row brought
none (counted from the best epoch, or from before the first if none improved: the torch
discriminator's rule), or after ``max_epochs``. With ``min_updates``, the epochs before that
many minibatch steps are a burn-in: the watched loss neither stops the fit nor picks its
parameters there (a small watched set's loss can favour the near-untrained model, whose
predictions sit at 1/2, over one that orders the pairs but is sure of a few wrong ones).
Only the parameters are restored: the optimiser's moments stay those of the last epoch run
(as the torch fits did), and the next fit warm-starts from both.

The whole epoch (every minibatch step, the watched loss and the best-parameter bookkeeping) is
one jitted call, :func:`run_epoch`; the Python loop around it reads back one boolean per epoch
to decide whether to stop. Permutations are drawn on the host with numpy, so a fit consumes the
caller's generator exactly as the torch fits did.

Shapes are padded so that a fit compiles once per size bucket, not once per label count: the
pairs to ``bucket(N, LEAST_PAIRS)`` rows (padding rows cost memory only: minibatches gather
real rows), the watched indices to ``bucket(W, LEAST_WATCH)``, and each epoch's minibatch
indices to ``[ceil(rows / batch_size), ..., batch_size]`` with a 0/1 mask; the number of real
minibatches is a traced loop bound (a ``while`` loop inside the jit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any, Protocol

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct, traverse_util

from gapref.types import LabeledPairs

Params = Any
"""A flax parameter pytree (``{"params": ...}``)."""
Data = Any
"""A pytree of device arrays that minibatch indices point into (e.g. :class:`PairData`)."""

MIN_IMPROVEMENT = 1e-4
"""A watched loss must fall below the best so far by this much to count as an improvement."""
LEAST_BUCKET = 16
"""Smallest padded size of a batch: below it, padding costs nothing worth a compile."""
LEAST_PAIRS = 512
"""Smallest padded row count of :class:`PairData`. Padding rows are never gathered, so a large
floor costs a few MB and saves a compile per label count below it (a run's first rounds)."""
LEAST_WATCH = 32
"""Smallest padded size of the watched set (its padding is evaluated each epoch)."""


class Objective(Protocol):
    """What the fit loop needs of a model. Hashable: it is a static argument of the jit.

    Two objectives that compare equal share compiled code, so an implementation should hold
    only what changes the computation (network sizes, learning rate), never arrays.
    """

    def optimizer(self) -> optax.GradientTransformation:
        """The optimiser the minibatch steps use."""
        ...

    def loss(
        self, params: Params, data: Data, idx: jax.Array, mask: jax.Array, key: jax.Array
    ) -> jax.Array:
        """The 0-d training loss of one minibatch: rows ``idx`` of ``data``, where ``mask``
        (same shape as ``idx``, 1.0 real, 0.0 padding) is 1. ``key`` drives dropout, if any."""
        ...

    def watch_loss(self, params: Params, data: Data, idx: jax.Array, mask: jax.Array) -> jax.Array:
        """The 0-d loss on the watched rows ``idx`` ``[W]`` (``mask`` ``[W]``) that early
        stopping follows (deterministic: no dropout)."""
        ...


@struct.dataclass
class PairData:
    """Labeled pairs on the device, padded to a bucket of ``C`` rows.

    x1, x2 ``[C, H, O + A]``: each segment's observations and actions side by side; p ``[C]``
    P(first preferred); w ``[C]`` the weight of each pair's cross-entropy. Padding rows are
    zero and never indexed by a real (mask 1) minibatch entry.
    """

    x1: jax.Array
    x2: jax.Array
    p: jax.Array
    w: jax.Array

    @classmethod
    def from_labeled(cls, data: LabeledPairs, weights: np.ndarray | None = None) -> PairData:
        """Upload ``data`` (``N`` pairs, ``weights`` ``[N]`` or ones), padded to
        ``bucket(N, LEAST_PAIRS)`` rows."""
        n = len(data)
        rows = bucket(n, LEAST_PAIRS)
        w = np.ones(n, np.float32) if weights is None else np.asarray(weights, np.float32)
        if w.shape != (n,):
            raise ValueError(f"weights has shape {w.shape}; one weight per pair, ({n},), is needed")
        x1 = np.concatenate([data.obs1, data.act1], -1).astype(np.float32)
        x2 = np.concatenate([data.obs2, data.act2], -1).astype(np.float32)
        return cls(
            x1=jnp.asarray(pad_rows(x1, rows)),
            x2=jnp.asarray(pad_rows(x2, rows)),
            p=jnp.asarray(pad_rows(np.asarray(data.p, np.float32), rows)),
            w=jnp.asarray(pad_rows(w, rows)),
        )


@struct.dataclass
class FitState:
    """What an epoch changes: the parameters, the optimiser's state and the best epoch's
    parameters with their watched loss (0-d; ``inf`` before the first epoch)."""

    params: Params
    opt_state: optax.OptState
    best_params: Params
    best_loss: jax.Array


@dataclass(frozen=True)
class FitOutcome:
    """What :func:`fit_early_stopped` did.

    ``params`` are the best epoch's (the last epoch's if no epoch improved, e.g. a NaN loss);
    ``opt_state`` is the last epoch's; ``best_epoch`` is 0-based, -1 if none improved.
    """

    params: Params
    opt_state: optax.OptState
    epochs: int
    best_epoch: int
    best_loss: float


def init_torch_uniform(module: nn.Module, key: jax.Array, *example: Any) -> Params:
    """Parameters for ``module`` (applied to ``example`` inputs) drawn as torch's ``nn.Linear``
    draws them: every kernel and bias entry i.i.d. ``U(±1/sqrt(fan_in))`` of its layer.

    The distribution of :class:`gapref.rl.nets.Dense`, but one uniform draw for the whole
    tree instead of one per array: XLA on a CPU takes about half a second to compile each
    threefry draw, so ``module.init`` under jit costs seconds, this a fraction of one. Every
    leaf must be a ``kernel`` ``[..., fan_in, out]`` or the ``bias`` beside one.
    """
    shapes = traverse_util.flatten_dict(jax.eval_shape(module.init, key, *example))
    bounds, sizes = {}, {}
    for path, leaf in shapes.items():
        if path[-1] not in ("kernel", "bias"):
            raise ValueError(f"cannot draw parameter {'/'.join(path)}: not a kernel or bias")
        fan_in = shapes[(*path[:-1], "kernel")].shape[-2]
        bounds[path], sizes[path] = 1.0 / float(fan_in) ** 0.5, math.prod(leaf.shape)
    u = jax.random.uniform(key, (sum(sizes.values()),), jnp.float32, -1.0, 1.0)
    params, offset = {}, 0
    for path, leaf in shapes.items():
        params[path] = bounds[path] * u[offset : offset + sizes[path]].reshape(leaf.shape)
        offset += sizes[path]
    return traverse_util.unflatten_dict(params)


def bucket(n: int, least: int = LEAST_BUCKET) -> int:
    """The padded size of ``n`` rows: the next power of two, at least ``least``."""
    return max(least, 1 << max(0, int(n) - 1).bit_length())


def pad_rows(x: np.ndarray, rows: int) -> np.ndarray:
    """``x`` ``[N, ...]`` with zero rows appended up to ``[rows, ...]`` (``rows >= N``)."""
    if x.shape[0] == rows:
        return x
    pad = np.zeros((rows - x.shape[0], *x.shape[1:]), x.dtype)
    return np.concatenate([x, pad])


def padded_indices(idx: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``idx`` ``[..., n]`` padded on its last axis to ``size`` with row 0: (indices int32,
    mask float32 ``[..., size]``, 1.0 on the real entries)."""
    n = idx.shape[-1]
    out = np.zeros((*idx.shape[:-1], size), np.int32)
    out[..., :n] = idx
    mask = np.zeros(size, np.float32)
    mask[:n] = 1.0
    return out, np.broadcast_to(mask, out.shape).copy()


def epoch_minibatches(
    perm: np.ndarray, batch_size: int, max_steps: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """Cut permutation(s) ``perm`` ``[..., n]`` into ``ceil(n / batch_size)`` minibatches.

    Returns indices int32 and mask float32, both ``[max_steps, ..., batch_size]`` (steps past
    the real ones and the tail of the last are padding), and the number of real steps. A leading
    ``[M]`` axis of ``perm`` (one permutation per ensemble member) is kept after the steps axis.
    """
    n = perm.shape[-1]
    steps = math.ceil(n / batch_size)
    if steps > max_steps:
        raise ValueError(f"{n} rows need {steps} minibatches of {batch_size}; room for {max_steps}")
    idx, mask = padded_indices(perm, max_steps * batch_size)
    lead = perm.shape[:-1]
    idx = np.moveaxis(idx.reshape(*lead, max_steps, batch_size), -2, 0)
    mask = np.moveaxis(mask.reshape(*lead, max_steps, batch_size), -2, 0)
    return np.ascontiguousarray(idx), np.ascontiguousarray(mask), steps


@partial(jax.jit, static_argnums=(0,))
def run_epoch(
    objective: Objective,
    state: FitState,
    data: Data,
    idx: jax.Array,
    mask: jax.Array,
    num_steps: jax.Array | int,
    watch_idx: jax.Array,
    watch_mask: jax.Array,
    key: jax.Array,
    epoch: jax.Array | int,
) -> tuple[FitState, jax.Array, jax.Array]:
    """One epoch: ``num_steps`` optimiser steps on minibatches ``idx[i]``/``mask[i]``
    (``[S, ..., B]``, S >= num_steps), then the watched loss and the best-parameter update.

    Returns the new state, the watched loss (0-d) and whether it improved on the best (0-d
    bool). Step ``i`` of epoch ``epoch`` draws its dropout key as
    ``fold_in(fold_in(key, epoch), i)``.
    """
    optimizer = objective.optimizer()
    key = jax.random.fold_in(key, epoch)

    def step(i: jax.Array, carry: tuple[Params, optax.OptState]) -> tuple[Params, optax.OptState]:
        params, opt_state = carry
        grads = jax.grad(objective.loss)(params, data, idx[i], mask[i], jax.random.fold_in(key, i))
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    params, opt_state = jax.lax.fori_loop(0, num_steps, step, (state.params, state.opt_state))
    watched = objective.watch_loss(params, data, watch_idx, watch_mask)
    improved = watched < state.best_loss - MIN_IMPROVEMENT  # False for a NaN loss
    best_params = jax.tree.map(
        lambda new, old: jnp.where(improved, new, old), params, state.best_params
    )
    best_loss = jnp.where(improved, watched, state.best_loss)
    return FitState(params, opt_state, best_params, best_loss), watched, improved


def fit_early_stopped(
    objective: Objective,
    params: Params,
    opt_state: optax.OptState,
    data: Data,
    train_idx: np.ndarray,
    watch_idx: np.ndarray,
    rng: np.random.Generator,
    key: jax.Array,
    *,
    max_epochs: int,
    batch_size: int,
    patience: int,
    members: int | None = None,
    min_updates: int = 0,
    repeats: int = 1,
) -> FitOutcome:
    """Fit ``objective`` from ``params``/``opt_state`` on rows ``train_idx`` of ``data``,
    early-stopped on the loss of rows ``watch_idx``.

    ``members=None``: each epoch walks one permutation of ``train_idx`` (minibatch indices
    ``[B]``). ``members=M``: each of an ensemble's M members walks its own permutation
    (indices ``[M, B]``), drawn one after the other from ``rng``. ``data`` must have at least
    ``len(train_idx)`` rows; its row count sets the padding of the minibatch steps. ``key``
    drives dropout (see :func:`run_epoch`). ``min_updates``: minibatch steps (per member)
    before the watched loss may stop the fit or choose its parameters; ``max_epochs`` still
    bounds the fit. ``repeats``: each epoch walks every row of ``train_idx`` this many times
    (QPA's augmented copies: each minibatch step draws its own key, so its own crops).
    """
    rows = jax.tree.leaves(data)[0].shape[0]
    max_steps = max(1, math.ceil(rows * repeats / batch_size))
    train_idx = np.tile(np.asarray(train_idx), repeats)
    w_idx, w_mask = padded_indices(np.asarray(watch_idx), bucket(len(watch_idx), LEAST_WATCH))
    w_idx_d, w_mask_d = jnp.asarray(w_idx), jnp.asarray(w_mask)
    unbeaten = jnp.asarray(jnp.inf, jnp.float32)
    state = FitState(params, opt_state, params, unbeaten)
    best_epoch, epochs, updates = -1, 0, 0
    for epoch in range(max_epochs):
        if updates < min_updates:  # burn-in: this epoch's parameters count as the best
            state = FitState(state.params, state.opt_state, state.best_params, unbeaten)
        epochs = epoch + 1
        if members is None:
            perm = rng.permutation(train_idx)
        else:
            perm = np.stack([rng.permutation(train_idx) for _ in range(members)])
        idx, mask, steps = epoch_minibatches(perm, batch_size, max_steps)
        state, _, improved = run_epoch(
            objective,
            state,
            data,
            jnp.asarray(idx),
            jnp.asarray(mask),
            steps,
            w_idx_d,
            w_mask_d,
            key,
            epoch,
        )
        updates += steps
        if bool(improved):
            best_epoch = epoch
        elif epoch - best_epoch >= patience:
            break
    final = state.best_params if best_epoch >= 0 else state.params
    return FitOutcome(
        params=final,
        opt_state=state.opt_state,
        epochs=epochs,
        best_epoch=best_epoch,
        best_loss=float(state.best_loss),
    )


# --- Shared by both preference models ------------------------------------------------------


def sigmoid(x: np.ndarray) -> np.ndarray:
    """The logistic function on numpy arrays, clipped so that exp never overflows."""
    return 1.0 / (1.0 + np.exp(-np.clip(x, -50, 50)))


def to_numpy(tree: Any) -> Any:
    """A flax pytree (parameters, optimiser state) as plain numpy data, for a checkpoint."""
    return jax.tree.map(np.asarray, flax.serialization.to_state_dict(tree))


def from_numpy(template: Any, saved: Any) -> Any:
    """Inverse of :func:`to_numpy`, shaped like ``template``."""
    return jax.tree.map(jnp.asarray, flax.serialization.from_state_dict(template, saved))


def restore(params: Params, opt_state: Any, saved: dict[str, Any], sizes: str) -> tuple[Any, Any]:
    """``saved["params"]`` and ``saved["opt_state"]`` (from :func:`to_numpy`) shaped like the
    model's own ``params`` and ``opt_state``.

    Raises:
        ValueError: naming the model's ``sizes``, if the checkpoint's networks differ.
    """
    restored = from_numpy(params, saved["params"])
    if jax.tree.map(jnp.shape, restored) != jax.tree.map(jnp.shape, params):
        raise ValueError(f"the checkpoint's {sizes}")
    return restored, from_numpy(opt_state, saved["opt_state"])


def pair_loss_accuracy(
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
