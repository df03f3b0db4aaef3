"""The paper's "adversarial neural network" (criterion C2) in JAX: it answers for the person.

``Y(τ) = σ(ℓ(τ))`` with ``ℓ(τ)`` the mean over the segment's steps of an MLP on (s, a), two
hidden layers of 64 as in the paper. It is trained on human labels only, with eq. 1's binary
cross-entropy: the preferred segment of a pair is a positive (target 1), the other a negative
(target 0); "equal" answers are left out. It sees few labels, so it is regularised (dropout,
weight decay) and judged by K-fold cross-validation: each decided human pair is predicted once
by a discriminator fitted, early-stopped, on the other folds. Those out-of-fold predictions
give the accuracy that decides trust and calibrate a temperature T so that its pairwise
probability

    q(τ1 ≻ τ2) = σ((ℓ(τ1) − ℓ(τ2)) / T)

means what it says; the discriminator that answers is then fitted on every pair for the
folds' median number of epochs. (A single 20% hold-out of 50 labels judged trust on 10 pairs:
in the 100k grid it kept two of three seeds whose discriminators ordered 0.9 of fresh pairs
right from ever being trusted.)

The paper's literal label (eq. 6 with independent ``Y(τ1)``, ``Y(τ2)``) is
``label_form="literal"``; see ``docs/method.md`` for why it is the soft label
``(1 + Y(τ1) − Y(τ2)) / 2`` up to a constant.

The port of gapref 0.1's torch discriminator: same maths, same fit (the shared
:mod:`gapref.preference.fit` loop), numpy at the boundary.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Annotated, Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from gapref.checks import AT_LEAST_ZERO, POSITIVE, Range
from gapref.preference.discriminator_fns import (
    DiscriminatorSpec,
    eval_logits,
    init_params,
)
from gapref.preference.fit import (
    FitOutcome,
    PairData,
    bucket,
    fit_early_stopped,
    pad_rows,
    restore,
    sigmoid,
    to_numpy,
)
from gapref.types import LabeledPairs, Segment, oracle_agreement

LABEL_FORMS = ("pairwise", "literal")
#: Label smoothing used when calibrating the temperature on held-out human pairs.
CALIBRATION_SMOOTHING = 0.05
_TEMPERATURES = np.exp(np.linspace(np.log(0.05), np.log(20.0), 60))
SEGMENT_CHUNK = 256
"""Segments per chunk when predicting logits (padding below it goes by buckets)."""


@dataclass(frozen=True)
class DiscriminatorConfig:
    """The discriminator (gan-50, gan-175): its sizes, regularisation, label form and fit
    schedule (defaults: gapref 0.1's torch discriminator's, unchanged)."""

    hidden: Annotated[tuple[int, ...], tyro.conf.arg(name="discriminator_hidden")] = (64, 64)
    """Hidden layer sizes of its per-step MLP (the paper's: 64 64)."""
    lr: Annotated[float, tyro.conf.arg(name="discriminator_lr")] = 3e-4
    """AdamW learning rate of the discriminator."""
    weight_decay: Annotated[float, tyro.conf.arg(name="discriminator_weight_decay")] = 1e-3
    """AdamW's decoupled weight decay of the discriminator (it sees few labels)."""
    dropout: Annotated[float, tyro.conf.arg(name="discriminator_dropout")] = 0.1
    """Dropout rate after each hidden layer while it trains, in [0, 1) (it sees few labels)."""
    label_form: Annotated[str, tyro.conf.arg(name="discriminator_label")] = "pairwise"
    """Its label for a pair: pairwise, the calibrated q = sigmoid((l1 - l2)/T); or literal,
    (1 + Y(t1) - Y(t2)) / 2, what the paper's eq. 6 amounts to."""
    max_epochs: Annotated[int, tyro.conf.arg(name="discriminator_epochs")] = 400
    """Most epochs of one discriminator fit."""
    batch_size: Annotated[int, tyro.conf.arg(name="discriminator_batch")] = 32
    """Labeled pairs per discriminator minibatch."""
    folds: Annotated[int, tyro.conf.arg(name="discriminator_folds")] = 5
    """Folds of the cross-validation that judges trust and calibrates T, at least 2 (fewer
    when there are under two decided pairs a fold)."""
    patience: Annotated[int, tyro.conf.arg(name="discriminator_patience")] = 40
    """A discriminator fit stops after this many epochs without a lower held-out loss."""

    def check(self) -> None:
        """ValueError (one sentence) for a value the discriminator cannot use."""
        if self.label_form not in LABEL_FORMS:
            raise ValueError(f"label_form {self.label_form!r} is unknown; accepted: {LABEL_FORMS}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout {self.dropout!r} is not a rate; accepted: 0 <= dropout < 1")
        if self.folds < 2:
            raise ValueError(f"folds {self.folds!r} is too few; accepted: an integer >= 2")

    RANGES: ClassVar[dict[str, Range]] = {
        "dropout": Range(0.0, 1.0, high_in=False),
        "lr": POSITIVE,
        "weight_decay": AT_LEAST_ZERO,
        "max_epochs": POSITIVE,
        "batch_size": POSITIVE,
        "patience": POSITIVE,
        "folds": Range(low=2),
    }
    """What each number accepts (gapref.checks)."""


@dataclass(frozen=True)
class DiscriminatorFit:
    """What one discriminator fit did. Accuracies are pairwise (which segment is preferred);
    ``heldout_accuracy`` is the cross-validated one, over the ``num_heldout`` pairs predicted
    out of fold (NaN and 0 below four decided pairs)."""

    train_accuracy: float
    heldout_accuracy: float
    temperature: float
    num_labels: int
    num_heldout: int
    epochs: int
    folds: int = 0
    out_of_fold_q: np.ndarray | None = None
    """``[len(data)]``: each decided pair's calibrated q from the fold that did not train on
    it (NaN for ties); None without cross-validation."""


class Discriminator:
    """C2: a per-segment preference classifier trained on the person's labels (eq. 1).

    Build it from a :class:`DiscriminatorConfig` (``config=``) or from keyword
    arguments; an argument given overrides the config's field. ``seed`` makes the JAX key of
    the initialisation and of the dropout masks (each fit splits it; it is checkpointed).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...] | None = None,
        lr: float | None = None,
        weight_decay: float | None = None,
        dropout: float | None = None,
        label_form: str | None = None,
        seed: int = 0,
        *,
        config: DiscriminatorConfig | None = None,
    ) -> None:
        given: dict[str, Any] = {
            "hidden": hidden,
            "lr": lr,
            "weight_decay": weight_decay,
            "dropout": dropout,
            "label_form": label_form,
        }
        config = replace(
            config or DiscriminatorConfig(), **{k: v for k, v in given.items() if v is not None}
        )
        self.config = replace(config, hidden=tuple(config.hidden))
        self.config.check()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self._spec = DiscriminatorSpec(
            self.obs_dim + self.act_dim,
            self.config.hidden,
            self.config.dropout,
            self.config.lr,
            self.config.weight_decay,
        )
        init_key, self._key = jax.random.split(jax.random.key(seed))
        self.params, self.opt_state = init_params(self._spec, init_key)
        self.temperature = 1.0
        self.fitted = False

    @property
    def label_form(self) -> str:
        return self.config.label_form

    # --- predictions ---------------------------------------------------------------------
    def logits(self, obs: np.ndarray, act: np.ndarray, params: Any = None) -> np.ndarray:
        """ℓ(τ) ``[N]`` for segments ``[N, H, O]``, ``[N, H, A]``: the mean per-step logit, in
        evaluation mode (no dropout); ``params``: another fit's network (a fold's)."""
        params = self.params if params is None else params
        x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).astype(np.float32)
        out = []
        for start in range(0, max(len(x), 1), SEGMENT_CHUNK):
            chunk = x[start : start + SEGMENT_CHUNK]
            rows = min(bucket(len(chunk)), SEGMENT_CHUNK)
            padded = jnp.asarray(pad_rows(chunk, rows))
            out.append(np.asarray(eval_logits(self._spec, params, padded))[: len(chunk)])
        return np.concatenate(out)

    def pair_logits(self, pairs: list[tuple[Segment, Segment]]) -> tuple[np.ndarray, np.ndarray]:
        """(ℓ(τ1), ℓ(τ2)), each ``[N]``, in evaluation mode (no dropout)."""
        l1 = self.logits(np.stack([a.obs for a, _ in pairs]), np.stack([a.act for a, _ in pairs]))
        l2 = self.logits(np.stack([b.obs for _, b in pairs]), np.stack([b.act for _, b in pairs]))
        return l1, l2

    def label_probability(self, pairs: list[tuple[Segment, Segment]]) -> np.ndarray:
        """The discriminator's label for each pair: P(first preferred) ``[N]``.

        ``pairwise``: the calibrated q = σ((ℓ1 − ℓ2)/T). ``literal``: (1 + Y(τ1) − Y(τ2)) / 2,
        the soft label that eq. 6 amounts to (docs/method.md).
        """
        l1, l2 = self.pair_logits(pairs)
        if self.label_form == "literal":
            return (1.0 + sigmoid(l1) - sigmoid(l2)) / 2.0
        return sigmoid((l1 - l2) / self.temperature)

    def oracle_accuracy(self, pairs: list[tuple[Segment, Segment]]) -> float:
        """GAN-test: share of pairs ordered as the true return orders them (ties left out)."""
        l1, l2 = self.pair_logits(pairs)
        return oracle_agreement(pairs, l1 > l2)

    # --- training ------------------------------------------------------------------------
    def fit(
        self,
        data: LabeledPairs,
        rng: np.random.Generator,
        max_epochs: int | None = None,
        batch_size: int | None = None,
        folds: int | None = None,
        patience: int | None = None,
    ) -> DiscriminatorFit:
        """Fit eq. 1 on human-labelled pairs (ties left out), each fit from a fresh network.

        K-fold cross-validation (module docstring) gives the held-out accuracy that decides
        whether the discriminator may answer for the person and the temperature T; the
        answering network is then fitted on every decided pair for the folds' median epochs.
        Arguments left ``None`` take the config's values.
        """
        cfg = self.config
        max_epochs = cfg.max_epochs if max_epochs is None else max_epochs
        decided = np.flatnonzero(data.p != 0.5)
        if len(decided) < 2:
            raise ValueError("the discriminator needs at least two decided human labels to fit")
        order = rng.permutation(decided)
        k = min(cfg.folds if folds is None else folds, len(order) // 2)
        pairs = PairData.from_labeled(data)
        p = np.asarray(data.p, np.float32)
        settings = {
            "batch_size": cfg.batch_size if batch_size is None else batch_size,
            "patience": cfg.patience if patience is None else patience,
        }
        out_of_fold = np.zeros(len(data), np.float32)
        epochs = max_epochs
        if k >= 2:
            best = []
            for fold in np.array_split(order, k):
                rest = order[~np.isin(order, fold)]
                outcome = self._fit_fresh(pairs, rest, fold, rng, max_epochs, **settings)
                l1 = self.logits(data.obs1[fold], data.act1[fold], outcome.params)
                l2 = self.logits(data.obs2[fold], data.act2[fold], outcome.params)
                out_of_fold[fold] = l1 - l2
                best.append(outcome.best_epoch + 1)
            epochs = max(1, int(np.median(best)))
        # Every pair, for the folds' epochs: nothing is left to watch, so it runs them all.
        final = self._fit_fresh(pairs, order, order, rng, epochs, settings["batch_size"], epochs)
        self.params, self.opt_state = final.params, final.opt_state
        l1, l2 = self.logits(data.obs1, data.act1), self.logits(data.obs2, data.act2)
        self.temperature = _calibrate(out_of_fold[order], p[order]) if k >= 2 else 1.0
        self.fitted = True
        out_of_fold_q = None
        if k >= 2:
            out_of_fold_q = np.full(len(data), np.nan)
            out_of_fold_q[order] = sigmoid(out_of_fold[order] / self.temperature)
        return DiscriminatorFit(
            train_accuracy=_accuracy(l1, l2, p, order),
            heldout_accuracy=(
                _accuracy(out_of_fold, np.zeros_like(out_of_fold), p, order)
                if k >= 2
                else float("nan")
            ),
            temperature=self.temperature,
            num_labels=len(decided),
            num_heldout=len(order) if k >= 2 else 0,
            epochs=final.epochs,
            folds=k if k >= 2 else 0,
            out_of_fold_q=out_of_fold_q,
        )

    def _fit_fresh(
        self,
        pairs: PairData,
        train: np.ndarray,
        watch: np.ndarray,
        rng: np.random.Generator,
        max_epochs: int,
        batch_size: int,
        patience: int,
    ) -> FitOutcome:
        """One early-stopped fit of a fresh network (its own init and dropout keys)."""
        init_key, fit_key, self._key = jax.random.split(self._key, 3)
        params, opt_state = init_params(self._spec, init_key)
        return fit_early_stopped(
            self._spec,
            params,
            opt_state,
            pairs,
            train,
            watch,
            rng,
            fit_key,
            max_epochs=max_epochs,
            batch_size=batch_size,
            patience=patience,
        )

    def confident_contradictions(
        self, data: LabeledPairs, threshold: float = 0.9, q: np.ndarray | None = None
    ) -> list[tuple[int, float, float]]:
        """Human labels the calibrated discriminator confidently contradicts.

        Returns ``(query_id, label, q)`` for decided labels where q ≥ ``threshold`` against a
        label of 0, or q ≤ 1 − ``threshold`` against a label of 1: likely mistakes (the paper's
        "fatigue" remark). ``q`` ``[len(data)]``: the probabilities to judge by, e.g. a fit's
        ``out_of_fold_q`` (NaN: not judged); by default this network's own, fitted on the very
        labels it judges (on Hopper it flagged more precisely than the folds' q:
        ``benchmarks/flagged_labels.py``).
        """
        if len(data) == 0:
            return []
        if q is None:
            l1, l2 = self.logits(data.obs1, data.act1), self.logits(data.obs2, data.act2)
            q = sigmoid((l1 - l2) / self.temperature)
        bad = ((data.p == 0.0) & (q >= threshold)) | ((data.p == 1.0) & (q <= 1 - threshold))
        return [
            (int(data.query_ids[i]), float(data.p[i]), float(q[i])) for i in np.flatnonzero(bad)
        ]

    # --- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Network, AdamW moments, temperature and key as numpy arrays and Python values."""
        return {
            "params": to_numpy(self.params),
            "opt_state": to_numpy(self.opt_state),
            "temperature": self.temperature,
            "fitted": self.fitted,
            "key": np.asarray(jax.random.key_data(self._key)),
            "config": asdict(self.config),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave, into a discriminator of the same sizes."""
        self.params, self.opt_state = restore(
            self.params,
            self.opt_state,
            state,
            f"discriminator has other sizes than this one (obs {self.obs_dim} + act "
            f"{self.act_dim}, hidden {self.config.hidden})",
        )
        self.temperature = float(state["temperature"])
        self.fitted = bool(state["fitted"])
        self._key = jax.random.wrap_key_data(jnp.asarray(state["key"]))


# --- Helpers ------------------------------------------------------------------------------


def _accuracy(l1: np.ndarray, l2: np.ndarray, p: np.ndarray, idx: np.ndarray) -> float:
    if len(idx) == 0:
        return float("nan")
    return float(np.mean((l1[idx] > l2[idx]) == (p[idx] > 0.5)))


def _calibrate(diff: np.ndarray, p: np.ndarray) -> float:
    """Temperature with the lowest held-out pairwise NLL of σ(``diff`` / T) (a grid: one
    parameter), ``diff`` = ℓ1 − ℓ2 and ``p`` ``[K]`` on the held-out pairs.

    The held-out labels are smoothed by ``CALIBRATION_SMOOTHING`` (people make mistakes):
    with a handful of held-out pairs all answered right, the unsmoothed NLL would drive T
    to zero and make every answer look certain.
    """
    eps = CALIBRATION_SMOOTHING
    target = p * (1 - 2 * eps) + eps
    x = diff[None, :].astype(np.float64) / _TEMPERATURES[:, None]  # [T, K]
    losses = (np.logaddexp(0.0, x) - target * x).mean(-1)
    return float(_TEMPERATURES[int(np.argmin(losses))])
