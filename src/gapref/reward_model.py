"""The reward model r̂(s, a): an ensemble of MLPs fitted to preferences (paper eqs. 4-5).

A segment's predicted return is the sum of r̂ over its steps; the Bradley-Terry model turns two
returns into a preference probability, P(τ1 ≻ τ2) = σ(R̂1 − R̂2) (eq. 4), and the loss is the
cross-entropy against the label p (eq. 5). Each member sees its own shuffle of the labels, so
the ensemble's disagreement measures what the labels leave open. Rewards given to the learner
are the ensemble mean, normalised to zero mean and unit standard deviation over the replay
buffer (the paper's reward normalisation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from gapref.nets import EnsembleMLP
from gapref.types import LabeledPairs, Segment, oracle_agreement


def bradley_terry_loss(
    returns1: torch.Tensor,
    returns2: torch.Tensor,
    p: torch.Tensor,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 5: −[p log P̂(τ1 ≻ τ2) + (1 − p) log P̂(τ2 ≻ τ1)], averaged over the last axis.

    ``returns*`` are ``[..., N]`` predicted segment returns, ``p`` ``[N]`` labels (soft labels
    from the discriminator make this eq. 6's L_g), ``weight`` ``[N]`` optional per-pair weights.
    """
    w = None if weight is None else weight.expand_as(returns1)
    return F.binary_cross_entropy_with_logits(returns1 - returns2, p.expand_as(returns1), weight=w)


def gan_loss_literal(
    returns1: torch.Tensor, returns2: torch.Tensor, y1: torch.Tensor, y2: torch.Tensor
) -> torch.Tensor:
    """Eq. 6 exactly as printed, with the discriminator's independent Y(τ1), Y(τ2), per pair.

    −[Y1 log P̂(τ1≻τ2) + (1−Y1) log P̂(τ2≻τ1)] − [Y2 log P̂(τ2≻τ1) + (1−Y2) log P̂(τ1≻τ2)].
    Collecting terms, this is exactly 2·CE(P̂, (1 + Y1 − Y2)/2): the trainer stores that soft
    label and doubles its weight (docs/method.md); this function is kept to test that reading.
    """
    log_p12 = F.logsigmoid(returns1 - returns2)
    log_p21 = F.logsigmoid(returns2 - returns1)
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
            "reward/val_accuracy": self.val_accuracy,
            "reward/epochs": float(self.epochs),
            "reward/num_labels": float(self.num_labels),
        }


class RewardModel:
    """Ensemble r̂(s, a) with Bradley-Terry training and buffer-wide normalisation."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        ensemble_size: int = 3,
        hidden: tuple[int, ...] = (64, 64),
        lr: float = 3e-4,
        device: torch.device | None = None,
    ) -> None:
        self.device = device or torch.device("cpu")
        self.net = EnsembleMLP(ensemble_size, obs_dim + act_dim, hidden, 1).to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=lr)
        self.ensemble_size = ensemble_size
        self.mean, self.std = 0.0, 1.0
        self.fitted = False

    # --- predictions -------------------------------------------------------------------
    def member_rewards(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Raw per-member rewards ``[n, B]`` for ``obs`` ``[B, O]``, ``act`` ``[B, A]``."""
        return self.net(torch.cat([obs, act], -1)).squeeze(-1)

    def segment_returns(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Per-member predicted returns ``[n, N]`` of segments ``[N, H, O]``, ``[N, H, A]``."""
        n, h = obs.shape[:2]
        r = self.member_rewards(obs.reshape(n * h, -1), act.reshape(n * h, -1))
        return r.reshape(self.ensemble_size, n, h).sum(-1)

    @torch.no_grad()
    def reward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The learner's reward ``[B]``: normalised ensemble mean (0 before the first fit)."""
        if not self.fitted:
            return torch.zeros(obs.shape[0], device=obs.device)
        return (self.member_rewards(obs, act).mean(0) - self.mean) / self.std

    @torch.no_grad()
    def pair_probabilities(self, pairs: list[tuple[Segment, Segment]]) -> np.ndarray:
        """Per-member P̂(first ≻ second) ``[n, N]`` for segment pairs."""
        o1, a1 = self._stack(pairs, 0, "obs"), self._stack(pairs, 0, "act")
        o2, a2 = self._stack(pairs, 1, "obs"), self._stack(pairs, 1, "act")
        return (
            torch.sigmoid(self.segment_returns(o1, a1) - self.segment_returns(o2, a2)).cpu().numpy()
        )

    def _stack(self, pairs: list[tuple[Segment, Segment]], which: int, key: str) -> torch.Tensor:
        arr = np.stack([getattr(pair[which], key) for pair in pairs])
        return torch.as_tensor(arr, dtype=torch.float32, device=self.device)

    # --- training ----------------------------------------------------------------------
    def fit(
        self,
        data: LabeledPairs,
        rng: np.random.Generator,
        max_epochs: int = 100,
        batch_size: int = 64,
        val_fraction: float = 0.1,
        patience: int = 10,
        weights: np.ndarray | None = None,
    ) -> FitResult:
        """Fit eq. 5 on labeled pairs, early-stopped on a held-out share of them.

        ``weights`` ``[N]`` scales each pair's cross-entropy: the GAN-assisted methods give
        the discriminator's labels the weight of L_g (eq. 6) beside the person's L_a (eq. 5).

        Warm-starts from the previous fit (labels accumulate over rounds). Keeps the
        parameters of the epoch with the lowest held-out loss.
        """
        n = len(data)
        if n == 0:
            raise ValueError("the reward model needs at least one labeled pair to fit")
        t = {
            k: torch.as_tensor(getattr(data, k), dtype=torch.float32, device=self.device)
            for k in ("obs1", "act1", "obs2", "act2", "p")
        }
        w = np.ones(n, np.float32) if weights is None else np.asarray(weights, np.float32)
        t["w"] = torch.as_tensor(w, device=self.device)
        order = rng.permutation(n)
        n_val = int(round(val_fraction * n)) if n >= 10 else 0
        val_idx, train_idx = order[:n_val], order[n_val:]
        best_loss, best_state, best_epoch, epochs_run = np.inf, None, 0, 0
        m = self.ensemble_size
        for epoch in range(max_epochs):
            epochs_run = epoch + 1
            # Each member walks its own permutation of the training labels.
            perms = np.stack([rng.permutation(train_idx) for _ in range(m)])
            for start in range(0, len(train_idx), batch_size):
                idx = torch.as_tensor(perms[:, start : start + batch_size], device=self.device)
                loss = self._member_loss(t, idx)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
            watch = val_idx if n_val else train_idx
            val_loss, _ = self._evaluate(t, watch)
            if val_loss < best_loss - 1e-4:
                best_loss, best_epoch = val_loss, epoch
                best_state = {k: v.clone() for k, v in self.net.state_dict().items()}
            elif epoch - best_epoch >= patience:
                break
        if best_state is not None:
            self.net.load_state_dict(best_state)
        train_loss, train_acc = self._evaluate(t, train_idx)
        _, val_acc = self._evaluate(t, val_idx) if n_val else (train_loss, train_acc)
        self.fitted = True
        return FitResult(
            loss=train_loss,
            train_accuracy=train_acc,
            val_accuracy=val_acc,
            epochs=epochs_run,
            num_labels=n,
        )

    def _member_loss(self, t: dict[str, torch.Tensor], idx: torch.Tensor) -> torch.Tensor:
        """Eq. 5 for each member on its own minibatch ``idx`` ``[n, b]``, summed over members."""
        m, b = idx.shape
        flat = idx.reshape(-1)
        h = t["obs1"].shape[1]

        def member_inputs(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
            x = torch.cat([obs[flat], act[flat]], -1)  # [m*b, H, O+A]
            return x.reshape(m, b * h, -1)

        r1 = self.net(member_inputs(t["obs1"], t["act1"])).reshape(m, b, h).sum(-1)
        r2 = self.net(member_inputs(t["obs2"], t["act2"])).reshape(m, b, h).sum(-1)
        p = t["p"][flat].reshape(m, b)
        w = t["w"][flat].reshape(m, b)
        return F.binary_cross_entropy_with_logits(r1 - r2, p, weight=w) * m

    @torch.no_grad()
    def _evaluate(self, t: dict[str, torch.Tensor], idx: np.ndarray) -> tuple[float, float]:
        """Ensemble-mean loss and accuracy on labels ``idx`` (ties excluded from accuracy)."""
        if len(idx) == 0:
            return float("nan"), float("nan")
        i = torch.as_tensor(idx, device=self.device)
        r1 = self.segment_returns(t["obs1"][i], t["act1"][i])
        r2 = self.segment_returns(t["obs2"][i], t["act2"][i])
        p = t["p"][i]
        loss = float(bradley_terry_loss(r1, r2, p, t["w"][i]))
        decided = p != 0.5
        if not bool(decided.any()):
            return loss, float("nan")
        pred_first = (r1 - r2).mean(0) > 0
        acc = (pred_first == (p > 0.5))[decided].float().mean()
        return loss, float(acc)

    @torch.no_grad()
    def update_normalisation(self, obs: torch.Tensor, act: torch.Tensor) -> None:
        """Set the learner's reward scale from (a sample of) the buffer's transitions."""
        r = self.member_rewards(obs, act).mean(0)
        self.mean = float(r.mean())
        self.std = float(r.std()) if r.numel() > 1 and float(r.std()) > 1e-8 else 1.0

    @torch.no_grad()
    def oracle_accuracy(self, pairs: list[tuple[Segment, Segment]]) -> float:
        """Share of pairs (true-return ties left out) the ensemble mean orders as the oracle."""
        return oracle_agreement(pairs, self.pair_probabilities(pairs).mean(0) > 0.5)

    def state_dict(self) -> dict[str, object]:
        return {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "mean": self.mean,
            "std": self.std,
            "fitted": self.fitted,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.net.load_state_dict(state["net"])  # type: ignore[arg-type]
        self.optimizer.load_state_dict(state["optimizer"])  # type: ignore[arg-type]
        self.mean, self.std = float(state["mean"]), float(state["std"])  # type: ignore[arg-type]
        self.fitted = bool(state["fitted"])
