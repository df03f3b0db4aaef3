"""Which labels a reward fit trusts: RIME's sample selection (Cheng et al., ICML 2024).

A person who slips teaches the reward model the wrong order on some pairs. Before each fit
after the first, the ensemble as it stands (fitted on the labels before) gives every labeled
pair its predicted probability P̂; a label's divergence from it is the cross-entropy
``KL = -log P̂(the answer given)``. Labels whose KL is under a moving threshold are trusted and
trained on; labels the ensemble is near-certain are wrong (``KL > -log flip_tau``) are trained
on flipped; the rest sit this fit out. Nothing is deleted: the store keeps every answer, and
the next fit judges every label again.

The threshold is RIME's: ``-log(x) + alpha x + min(beta_t v, 3)``, where ``x`` and ``v`` are
a running maximum and variance of the trusted labels' KL (exponential averages, RIME's
``RunningMeanStd`` in its ``fixed`` mode) and ``beta_t`` falls linearly from ``beta_start`` to
``beta_end`` over the first ``beta_fits`` fits, so that the model is trusted more as it learns.
RIME selects and updates these statistics every epoch; here one selection holds for a whole
fit (many epochs, early-stopped), and after it the statistics move as far as that many of
RIME's epoch updates would move them on the same divergences (an exponential average at rate
``lr`` applied ``epochs`` times). The first fit trains on every label and sets the statistics
from the divergences under the model it made. "Equal" answers (p = 0.5) carry no order to
flip and are always kept.

``out-of-fold`` judges each label by fits that never saw it. The labels are split into
:data:`OOF_SPLITS` folds; a fresh ensemble fitted on the other folds gives each held-out label
the probability of the answer it carries. A second pass fits the folds again without the
labels the first gave under :data:`OOF_FIRST_PASS`, so the judges learn less from the wrong
labels they have found, and a decided label whose answer the second pass gives under
:data:`OOF_BELOW` sits the fit out. It judges from the first fit on and keeps no statistics;
it costs ``2 x OOF_SPLITS`` extra fits from scratch a fit. On the final stores of nine runs of
250 person labels, offline, it caught 60% of the wrong labels at 0.78 precision where the
ensemble that had trained on them caught 36% at 0.84 (docs/experiments/noise.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from gapref.types import LabeledPairs


@dataclass(frozen=True)
class RimeConfig:
    """RIME's constants (its paper's defaults)."""

    alpha: float = 0.5
    beta_start: float = 3.0
    beta_end: float = 1.0
    beta_fits: int = 10
    flip_tau: float = 1e-3
    lr: float = 0.1


@dataclass
class RimeStats:
    """The running statistics of the trusted labels' KL; saved with the reward model."""

    kl_max: float = 0.0
    kl_mean: float = 0.0
    kl_var: float = 1.0
    count: int = 0
    fits: int = 0

    def state_dict(self) -> dict[str, float | int]:
        return asdict(self)

    @classmethod
    def from_state(cls, state: dict[str, float | int] | None) -> RimeStats:
        return cls() if state is None else cls(**state)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Selection:
    """One fit's verdict on its labels, by index into the fit's data: ``trusted`` and
    ``flipped`` are trained on (the flipped with 1 - p), ``dropped`` sit the fit out;
    ``divergence`` ``[N]`` is each label's KL under the ensemble that judged it."""

    trusted: np.ndarray
    flipped: np.ndarray
    dropped: np.ndarray
    threshold: float
    divergence: np.ndarray

    def apply(
        self, data: LabeledPairs, weights: np.ndarray | None
    ) -> tuple[LabeledPairs, np.ndarray | None]:
        """The labels (and their ``weights``) a fit trains on: the trusted as given, the
        flipped with 1 - p."""
        keep = np.concatenate([self.trusted, self.flipped])
        p = np.asarray(data.p, np.float32).copy()
        p[self.flipped] = 1.0 - p[self.flipped]
        kept = replace(data.take(keep), p=p[keep])
        return kept, None if weights is None else np.asarray(weights)[keep]

    def trusted_divergences(self, p: np.ndarray) -> np.ndarray:
        """The KL of the trusted labels that carry an order (what the statistics follow)."""
        keep = np.zeros(len(p), bool)
        keep[self.trusted] = True
        return self.divergence[keep & (p != 0.5)]


def label_divergence(p_hat: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Cross-entropy of each label ``p`` ``[N]`` under the prediction ``p_hat`` ``[N]``
    (both P(first preferred)): ``-p log p_hat - (1 - p) log(1 - p_hat)``."""
    q = np.clip(p_hat.astype(np.float64), 1e-8, 1.0 - 1e-8)
    p = p.astype(np.float64)
    return -(p * np.log(q) + (1.0 - p) * np.log(1.0 - q))


def rime_select(
    p_hat: np.ndarray, p: np.ndarray, stats: RimeStats, config: RimeConfig = RimeConfig()
) -> Selection:
    """RIME's selection of labels ``p`` ``[N]`` under the ensemble's mean prediction
    ``p_hat`` ``[N]``, by the statistics ``stats`` of the fits before (:func:`update`
    moves them once the fit is done)."""
    kl = label_divergence(p_hat, p)
    decided = p != 0.5
    x = stats.kl_max
    baseline = -math.log(x + 1e-8) + config.alpha * x
    progress = min(stats.fits / max(config.beta_fits, 1), 1.0)
    beta = config.beta_start + (config.beta_end - config.beta_start) * progress
    threshold = baseline + min(beta * stats.kl_var, 3.0)
    flip = decided & (kl > -math.log(config.flip_tau))
    trusted = ~decided | ((kl < threshold) & ~flip)
    dropped = ~trusted & ~flip
    return Selection(
        trusted=np.flatnonzero(trusted),
        flipped=np.flatnonzero(flip),
        dropped=np.flatnonzero(dropped),
        threshold=threshold,
        divergence=kl,
    )


def update(
    stats: RimeStats, kl: np.ndarray, epochs: int, config: RimeConfig = RimeConfig()
) -> None:
    """After a fit of ``epochs`` epochs that trusted labels of divergences ``kl``: RIME's
    running moments (``fixed`` mode) as ``epochs`` of its updates would leave them, the mean
    and the max ``epochs`` times an exponential step of rate ``lr`` toward the batch's, the
    variance pooled once with what came before."""
    stats.fits += 1
    if len(kl) == 0:
        return
    rate = 1.0 - (1.0 - config.lr) ** max(epochs, 1)
    batch_mean, batch_var, n = float(kl.mean()), float(kl.var()), len(kl)
    delta = batch_mean - stats.kl_mean
    total = stats.count + n
    pooled = stats.kl_var * stats.count + batch_var * n + delta**2 * stats.count * n / total
    stats.kl_mean += delta * rate
    stats.kl_max += (float(kl.max()) - stats.kl_max) * rate
    stats.kl_var = pooled / total
    stats.count = total


@dataclass(frozen=True)
class DenoiseScore:
    """How a selection did against the true return (simulated people only): of the
    person's ``wrong`` labels, ``caught`` were dropped or flipped; ``thrown`` right answers
    were dropped or flipped too."""

    wrong: int
    caught: int
    thrown: int

    @property
    def precision(self) -> float:
        judged = self.caught + self.thrown
        return self.caught / judged if judged else float("nan")

    @property
    def recall(self) -> float:
        return self.caught / self.wrong if self.wrong else float("nan")


def score_selection(
    p: np.ndarray, true_diff: np.ndarray, set_aside: np.ndarray, person: np.ndarray
) -> DenoiseScore:
    """Score labels ``p`` ``[N]`` set aside (dropped or flipped: ``set_aside`` ``[N]`` bool)
    against the true returns' difference ``true_diff`` ``[N]`` (first minus second), counting
    the ``person`` ``[N]`` (bool) labels only; "equal" answers and true ties are neither right
    nor wrong and are left out."""
    decided = person & (p != 0.5) & (true_diff != 0)
    wrong = decided & ((p > 0.5) != (true_diff > 0))
    right = decided & ~wrong
    return DenoiseScore(
        wrong=int(wrong.sum()),
        caught=int((wrong & set_aside).sum()),
        thrown=int((right & set_aside).sum()),
    )


OOF_SPLITS = 5
"""Folds of the out-of-fold judge."""
OOF_FIRST_PASS = 0.3
"""Labels the first pass gives their answer a probability under this are left out of the
second pass's fits."""
OOF_BELOW = 0.1
"""A decided label the second pass gives its answer a probability under this sits the fit
out."""

Judge = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``judge(train, held)``: fit a fresh reward model on the labels ``train`` (indices) and
return its P̂(first preferred) ``[len(held)]`` of the labels ``held``."""


def answer_probability(p_hat: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The probability ``[N]`` that the prediction ``p_hat`` (P(first preferred)) gives the
    answer ``p`` carries: ``p_hat`` for "first", ``1 - p_hat`` for "second", 0.5 for "equal"."""
    p_hat = np.asarray(p_hat, np.float64)
    return np.where(p == 0.5, 0.5, np.where(p > 0.5, p_hat, 1.0 - p_hat))


def out_of_fold_select(
    p: np.ndarray,
    judge: Judge,
    rng: np.random.Generator,
    splits: int = OOF_SPLITS,
    first_pass: float = OOF_FIRST_PASS,
    below: float = OOF_BELOW,
) -> Selection:
    """The out-of-fold selection of labels ``p`` ``[N]`` (module docstring); with fewer than
    two labels a fold, every label is trusted."""
    n = len(p)
    if n < 2 * splits:
        return Selection(
            trusted=np.arange(n),
            flipped=np.zeros(0, np.int64),
            dropped=np.zeros(0, np.int64),
            threshold=-math.log(below),
            divergence=np.zeros(n),
        )
    folds = np.array_split(rng.permutation(n), splits)
    rests = [np.sort(np.concatenate(folds[:k] + folds[k + 1 :])) for k in range(splits)]

    def judged(left_out: np.ndarray) -> np.ndarray:
        prob = np.empty(n)
        for held, rest in zip(folds, rests, strict=True):
            prob[held] = answer_probability(judge(rest[~left_out[rest]], held), p[held])
        return prob

    first = judged(np.zeros(n, bool))
    second = judged(first < first_pass)
    dropped = (p != 0.5) & (second < below)
    return Selection(
        trusted=np.flatnonzero(~dropped),
        flipped=np.zeros(0, np.int64),
        dropped=np.flatnonzero(dropped),
        threshold=-math.log(below),
        divergence=-np.log(np.clip(second, 1e-8, 1.0)),
    )


# --- The choices of --reward-denoise ------------------------------------------------------


class Denoiser:
    """One ``--reward-denoise`` choice: which labels a reward fit trains on, and what it
    keeps from one fit to the next (saved with the reward model). This base is ``none``:
    every label is trained on as given, and nothing is kept."""

    def select(
        self,
        p: np.ndarray,
        predict: Callable[[], np.ndarray] | None,
        judge: Judge,
        rng: np.random.Generator,
    ) -> Selection | None:
        """Before a fit of the labels ``p`` ``[N]``: its verdict on them, or None to train on
        every label as given. ``predict()`` gives the ensemble as it stands' P̂(first
        preferred) ``[N]`` of them (None before the first fit); ``judge`` fits fresh
        ensembles on some of them (:data:`Judge`)."""
        return None

    def after_fit(
        self,
        p: np.ndarray,
        selection: Selection | None,
        fitted: Callable[[], np.ndarray],
        epochs: int,
    ) -> None:
        """After the fit ``select`` chose for (``epochs`` epochs): ``fitted()`` gives the new
        ensemble's P̂ ``[N]`` of the labels it trained on."""
        return None

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        return None


@dataclass
class Rime(Denoiser):
    """``rime``: :func:`rime_select` before each fit after the first, by the statistics of
    the trusted labels' KL that :func:`update` moves after every fit."""

    stats: RimeStats = field(default_factory=RimeStats)
    config: RimeConfig = RimeConfig()

    def select(
        self,
        p: np.ndarray,
        predict: Callable[[], np.ndarray] | None,
        judge: Judge,
        rng: np.random.Generator,
    ) -> Selection | None:
        return None if predict is None else rime_select(predict(), p, self.stats, self.config)

    def after_fit(
        self,
        p: np.ndarray,
        selection: Selection | None,
        fitted: Callable[[], np.ndarray],
        epochs: int,
    ) -> None:
        if selection is not None:
            trusted = selection.trusted_divergences(p)
        else:  # the first fit trained on every label: judge them by the model it made
            trusted = label_divergence(fitted(), p)[p != 0.5]
        update(self.stats, trusted, epochs, self.config)

    def state_dict(self) -> dict[str, Any]:
        return self.stats.state_dict()

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        self.stats = RimeStats.from_state(state or None)


class OutOfFold(Denoiser):
    """``out-of-fold``: :func:`out_of_fold_select` before every fit; nothing is kept."""

    def select(
        self,
        p: np.ndarray,
        predict: Callable[[], np.ndarray] | None,
        judge: Judge,
        rng: np.random.Generator,
    ) -> Selection | None:
        return out_of_fold_select(p, judge, rng)


DENOISERS: dict[str, type[Denoiser]] = {
    "none": Denoiser,
    "rime": Rime,
    "out-of-fold": OutOfFold,
}
"""What ``--reward-denoise`` accepts, each name's :class:`Denoiser`."""
