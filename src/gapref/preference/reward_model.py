"""The reward model r̂(s, a) in JAX: an ensemble of MLPs fitted to preferences (paper eqs. 4-5).

A segment's predicted return is the sum of r̂ over its steps; the Bradley-Terry model turns two
returns into a preference probability, P(τ1 ≻ τ2) = σ(R̂1 − R̂2) (eq. 4), and the loss is the
cross-entropy against the label p (eq. 5). Each member sees its own shuffle of the labels, so
the ensemble's disagreement measures what the labels leave open. Rewards given to the learner
are the ensemble mean, normalised to zero mean and unit standard deviation over the replay
buffer (the paper's reward normalisation).

The port of gapref 0.1's torch reward model: same maths, same fit (the shared
:mod:`gapref.preference.fit` loop), numpy at the boundary; its settings are in
:mod:`~gapref.preference.reward_config`. The maths are pure functions in
:mod:`gapref.preference.reward_fns`; :func:`~gapref.preference.reward_fns.reward_fn` is the
learner's reward as a function of (params, mean, std), so the trainer can relabel a
device-held replay buffer without leaving JAX (:meth:`RewardModel.relabel`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gapref.preference.denoise import DENOISERS, Judge
from gapref.preference.dynamics import SelfPredictive
from gapref.preference.fit import (
    PairData,
    Params,
    bucket,
    fit_early_stopped,
    pad_rows,
    pair_loss_accuracy,
    restore,
    sigmoid,
    to_numpy,
)
from gapref.preference.reward_config import FitResult, RewardModelConfig
from gapref.preference.reward_fns import (
    RELABEL_CHUNK,
    Exploration,
    RewardSpec,
    SemiSupervisedPairs,
    init_params,
    member_rewards_chunk,
    relabel_fn,
    reward_chunk,
    segment_returns_chunk,
    semi_supervised,
)
from gapref.preference.scaling import input_scale
from gapref.preference.warm_start import warm_start
from gapref.types import LabeledPairs, Segment, oracle_agreement

SEGMENT_CHUNK = 256
"""Segments per chunk when predicting segment returns (padding below it goes by buckets)."""


# --- The model ------------------------------------------------------------------------------


class RewardModel:
    """Ensemble r̂(s, a) with Bradley-Terry training and buffer-wide normalisation.

    Build it from a :class:`RewardModelConfig` (``config=``) or from the arguments gapref
    0.1's torch model took; an argument given overrides the config's field. ``seed`` makes
    the JAX key of the members' initialisation; the fit's shuffles come from the ``rng`` it
    is given.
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
            label_noise=config.label_noise,
            input_norm=config.input_norm,
        )
        self.params, self.opt_state = init_params(self._spec, jax.random.key(seed))
        self.dynamics = None  # REED's head, kept across fits
        if config.dynamics_steps:
            head_key = jax.random.fold_in(jax.random.key(seed), 1)
            self.dynamics = SelfPredictive(self.params, config.dynamics_steps, config.lr, head_key)
        self.mean, self.std = 0.0, 1.0
        # RUNE's scale of the members' spread, on the device and with beta left at 0: each
        # member's mean and std over the buffer, then the spread's mean (set by
        # update_normalisation where the bonus is on).
        self.spread: Exploration | None = None
        self.fitted = False
        self.denoiser = DENOISERS[config.denoise]()

    @property
    def ensemble_size(self) -> int:
        return self.config.ensemble_size

    # --- predictions -------------------------------------------------------------------
    def member_rewards(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """Raw per-member rewards ``[n, B]`` for ``obs`` ``[B, O]``, ``act`` ``[B, A]``."""
        x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).astype(np.float32)
        return _chunked(lambda c: member_rewards_chunk(self.params, c), x, RELABEL_CHUNK)

    def segment_returns(self, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """Per-member predicted returns ``[n, N]`` of segments ``[N, H, O]``, ``[N, H, A]``."""
        x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).astype(np.float32)
        return _chunked(
            lambda c: segment_returns_chunk(self.params, c, self.act_dim), x, SEGMENT_CHUNK
        )

    def reward(self, obs: np.ndarray, act: np.ndarray, bonus: float = 0.0) -> np.ndarray:
        """The learner's reward ``[B]`` float32: normalised ensemble mean (0 before the first
        fit), for ``obs`` ``[B, O]``, ``act`` ``[B, A]``, plus RUNE's term at beta ``bonus``
        (:meth:`RewardModelConfig.bonus_at`, :class:`Exploration`)."""
        if not self.fitted:
            return np.zeros(np.shape(obs)[0], np.float32)
        x = np.concatenate([np.asarray(obs), np.asarray(act)], -1).astype(np.float32)
        params, mean, std = self.reward_params()
        explore = self.exploration(bonus)
        rows = _chunked(
            lambda c: reward_chunk(params, mean, std, c, explore)[None], x, RELABEL_CHUNK
        )
        return rows[0]

    def exploration(self, beta: float) -> Exploration | None:
        """RUNE's term at ``beta`` with the spread's scale of the last
        :meth:`update_normalisation`; None (nothing added) at 0 or before that."""
        if beta == 0.0 or self.spread is None:
            return None
        return self.spread._replace(beta=jnp.float32(beta))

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

    def relabel(
        self, obs: jax.Array, act: jax.Array, bonus: float = 0.0, chunk: int = RELABEL_CHUNK
    ) -> jax.Array:
        """The learner's reward ``[C]`` of device-held rows ``obs`` ``[C, O]``, ``act``
        ``[C, A]`` (with RUNE's term at ``bonus``, as :meth:`reward`): one jitted call,
        ``chunk`` rows at a time inside."""
        return relabel_fn(*self.reward_params(), obs, act, self.exploration(bonus), chunk=chunk)

    def _label_probabilities(self, data: LabeledPairs) -> np.ndarray:
        """The ensemble-mean P̂(first ≻ second) ``[N]`` of labeled pairs."""
        r1 = self.segment_returns(data.obs1, data.act1)
        r2 = self.segment_returns(data.obs2, data.act2)
        return np.asarray(sigmoid(r1 - r2).mean(0))

    def segment_scores(self, segments: list[Segment]) -> np.ndarray:
        """The ensemble-mean predicted return ``[N]`` of each segment."""
        obs = np.stack([s.obs for s in segments])
        act = np.stack([s.act for s in segments])
        return np.asarray(self.segment_returns(obs, act).mean(0))

    def pair_probabilities(self, pairs: list[tuple[Segment, Segment]]) -> np.ndarray:
        """Per-member P̂(first ≻ second) ``[n, N]`` for segment pairs (eq. 4)."""
        r1 = self.segment_returns(_stack(pairs, 0, "obs"), _stack(pairs, 0, "act"))
        r2 = self.segment_returns(_stack(pairs, 1, "obs"), _stack(pairs, 1, "act"))
        return sigmoid(r1 - r2).astype(np.float32)

    def _fold_judge(self, data: LabeledPairs, rng: np.random.Generator) -> Judge:
        """The out-of-fold judge of ``data``: a fresh ensemble of this one's settings (no
        denoising of its own), fitted on some of the labels, predicts others."""
        config = replace(self.config, denoise="none")

        def judge(train: np.ndarray, held: np.ndarray) -> np.ndarray:
            seed = int(rng.integers(2**31))
            model = RewardModel(self.obs_dim, self.act_dim, seed=seed, config=config)
            model.fit(data.take(train), rng)
            return model._label_probabilities(data.take(held))

        return judge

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
        transitions: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> FitResult:
        """Fit eq. 5 on labeled pairs, early-stopped on a held-out share of them.

        ``weights`` ``[N]`` scales each pair's cross-entropy: the GAN-assisted methods give
        the discriminator's labels the weight of L_g (eq. 6) beside the person's L_a (eq. 5).
        ``unlabeled``: SURF's pool of unlabeled pairs, both segments' observations and
        actions side by side ``[U, H, O + A]`` each, used when the config's
        ``pseudo_threshold`` is set. ``transitions``: the stored (obs, act, next obs) that
        REED's steps learn from first (``dynamics_steps``). Arguments left ``None`` take the
        config's values.

        Warm-starts from the previous fit (labels accumulate over rounds). Keeps the
        parameters of the epoch with the lowest held-out loss.
        """
        cfg = self.config
        if len(data) == 0:
            raise ValueError("the reward model needs at least one labeled pair to fit")
        labels, given = data, np.asarray(data.p)
        predict = (lambda: self._label_probabilities(labels)) if self.fitted else None
        selection = self.denoiser.select(given, predict, self._fold_judge(labels, rng), rng)
        if selection is not None:
            data, weights = selection.apply(data, weights)
        n = len(data)
        val_fraction = cfg.val_fraction if val_fraction is None else val_fraction
        order = rng.permutation(n)
        n_val = int(round(val_fraction * n)) if n >= 10 else 0
        val_idx, train_idx = order[:n_val], order[n_val:]
        if cfg.input_norm:
            self.params = {**self.params, **input_scale(data)}
        dynamics_loss = None
        if self.dynamics is not None and transitions is not None and len(transitions[0]):
            self.params, dynamics_loss = self.dynamics.train(self.params, transitions, rng)
        labeled = PairData.from_labeled(data, weights)
        pairs: PairData | SemiSupervisedPairs = labeled
        key = jax.random.key(0)  # unused without SURF: the members have no dropout
        surf = cfg.crop_min < 1.0 or cfg.pseudo_threshold is not None
        if surf:
            key = jax.random.key(int(rng.integers(2**31)))  # crops and unlabeled draws
        if cfg.pseudo_threshold is not None:
            pairs = semi_supervised(labeled, unlabeled, self._spec.in_dim, data.obs1.shape[1])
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
            min_updates=cfg.min_updates,
            repeats=cfg.augmentations,
        )
        self.params, self.opt_state = outcome.params, outcome.opt_state
        # Held-out and training numbers from one pass over every (real) pair.
        r1 = self.segment_returns(data.obs1, data.act1)
        r2 = self.segment_returns(data.obs2, data.act2)
        p = np.asarray(data.p, np.float32)
        fitted = lambda: np.asarray(sigmoid(r1 - r2).mean(0))  # noqa: E731
        self.denoiser.after_fit(given, selection, fitted, outcome.epochs)
        w = np.ones(n, np.float32) if weights is None else np.asarray(weights, np.float32)
        train_loss, train_acc = pair_loss_accuracy(r1, r2, p, w, train_idx)
        _, val_acc = pair_loss_accuracy(r1, r2, p, w, val_idx) if n_val else (train_loss, train_acc)
        self.fitted = True
        return FitResult(
            loss=train_loss,
            train_accuracy=train_acc,
            val_accuracy=val_acc,
            epochs=outcome.epochs,
            num_labels=n,
            selection=selection,
            dynamics_loss=dynamics_loss,
        )

    def warm_start(
        self, obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray, rng: np.random.Generator
    ) -> float:
        """RIME's warm start (``--reward-warm-start`` steps) on the stored transitions, as
        :func:`~gapref.preference.warm_start.warm_start` says; leaves the model unfitted (its
        reward stays 0 until the first preference fit, which starts from these parameters).
        The last step's mean squared error per member."""
        self.params, self.opt_state, loss = warm_start(
            self._spec, self.params, self.opt_state, self.config, (obs, act, next_obs), rng
        )
        return loss

    def update_normalisation(
        self, obs: np.ndarray | jax.Array, act: np.ndarray | jax.Array
    ) -> None:
        """Set the learner's reward scale from (a sample of) the buffer's transitions
        ``obs`` ``[B, O]``, ``act`` ``[B, A]`` (numpy, or device arrays as the buffer holds)."""
        members = None
        if isinstance(obs, jax.Array):
            r = np.asarray(relabel_fn(self.params, 0.0, 1.0, obs, jnp.asarray(act)))
        else:
            members = self.member_rewards(np.asarray(obs), np.asarray(act))
            r = members.mean(0)
        r = r.astype(np.float64)
        self.mean = float(r.mean())
        # torch's std is the unbiased one; kept so a checkpoint's scale means the same.
        std = float(r.std(ddof=1)) if r.size > 1 else 0.0
        self.std = std if std > 1e-8 else 1.0
        if self.config.uses_spread:
            if members is None:
                members = self.member_rewards(np.asarray(obs), np.asarray(act))
            m = members.astype(np.float64)
            shift, scale = m.mean(1), m.std(1)
            scale = np.where(scale > 1e-8, scale, 1.0)
            z = (m - shift[:, None]) / scale[:, None]
            self.spread = Exploration(
                jnp.float32(0.0),
                jnp.asarray(shift, jnp.float32),
                jnp.asarray(scale, jnp.float32),
                jnp.float32(z.std(0).mean()),
            )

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
            "rime": self.denoiser.state_dict(),  # the key of when RIME was the one denoiser
            "spread": None if self.spread is None else [np.asarray(x) for x in self.spread[1:]],
            "dynamics": None if self.dynamics is None else self.dynamics.state_dict(),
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
        self.denoiser.load_state_dict(state.get("rime"))  # absent from older checkpoints
        if self.dynamics is not None and state.get("dynamics") is not None:
            self.dynamics.load_state_dict(state["dynamics"])
        spread = state.get("spread")  # likewise
        self.spread = (
            None if spread is None else Exploration(jnp.float32(0.0), *map(jnp.asarray, spread))
        )


# --- Helpers ------------------------------------------------------------------------------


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
