"""The paper's "adversarial neural network" (criterion C2): it answers queries for the person.

``Y(τ) = σ(ℓ(τ))`` with ``ℓ(τ)`` the mean over the segment's steps of an MLP on (s, a), two
hidden layers of 64 as in the paper. It is trained on human labels only, with eq. 1's binary
cross-entropy: the preferred segment of a pair is a positive (target 1), the other a negative
(target 0); "equal" answers are left out. It sees few labels, so it is regularised (dropout,
weight decay) and early-stopped on held-out human pairs, and then calibrated: a temperature T
is fitted on the held-out pairs so that its pairwise probability

    q(τ1 ≻ τ2) = σ((ℓ(τ1) − ℓ(τ2)) / T)

means what it says. The paper's literal label (eq. 6 with independent ``Y(τ1)``, ``Y(τ2)``) is
``label_form="literal"``; see ``docs/method.md`` for why it is the soft label
``(1 + Y(τ1) − Y(τ2)) / 2`` up to a constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from gapref.types import LabeledPairs, Segment, oracle_agreement

LABEL_FORMS = ("pairwise", "literal")
#: Label smoothing used when calibrating the temperature on held-out human pairs.
CALIBRATION_SMOOTHING = 0.05
_TEMPERATURES = np.exp(np.linspace(np.log(0.05), np.log(20.0), 60))


@dataclass(frozen=True)
class DiscriminatorFit:
    """What one discriminator fit did. Accuracies are pairwise (which segment is preferred)."""

    train_accuracy: float
    heldout_accuracy: float
    temperature: float
    num_labels: int
    num_heldout: int
    epochs: int


class Discriminator:
    """C2: a per-segment preference classifier trained on the person's labels (eq. 1)."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...] = (64, 64),
        lr: float = 3e-4,
        weight_decay: float = 1e-3,
        dropout: float = 0.1,
        label_form: str = "pairwise",
        device: torch.device | None = None,
    ) -> None:
        if label_form not in LABEL_FORMS:
            raise ValueError(f"label_form {label_form!r} is unknown; accepted: {LABEL_FORMS}")
        self.device = device or torch.device("cpu")
        layers: list[nn.Module] = []
        sizes = [obs_dim + act_dim, *hidden]
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(fan_in, fan_out), nn.ReLU(), nn.Dropout(dropout)]
        layers.append(nn.Linear(sizes[-1], 1))
        self.net = nn.Sequential(*layers).to(self.device)
        self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=lr, weight_decay=weight_decay)
        self.label_form = label_form
        self.temperature = 1.0
        self.fitted = False

    # --- predictions ---------------------------------------------------------------------
    def logits(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """ℓ(τ) ``[N]`` for segments ``[N, H, O]``, ``[N, H, A]``: the mean per-step logit."""
        return self.net(torch.cat([obs, act], -1)).squeeze(-1).mean(-1)

    def _tensor(self, arrays: list[np.ndarray]) -> torch.Tensor:
        return torch.as_tensor(np.stack(arrays), dtype=torch.float32, device=self.device)

    @torch.no_grad()
    def pair_logits(self, pairs: list[tuple[Segment, Segment]]) -> tuple[np.ndarray, np.ndarray]:
        """(ℓ(τ1), ℓ(τ2)), each ``[N]``, in evaluation mode (no dropout)."""
        self.net.eval()
        l1 = self.logits(
            self._tensor([a.obs for a, _ in pairs]), self._tensor([a.act for a, _ in pairs])
        )
        l2 = self.logits(
            self._tensor([b.obs for _, b in pairs]), self._tensor([b.act for _, b in pairs])
        )
        return l1.cpu().numpy(), l2.cpu().numpy()

    def label_probability(self, pairs: list[tuple[Segment, Segment]]) -> np.ndarray:
        """The discriminator's label for each pair: P(first preferred) ``[N]``.

        ``pairwise``: the calibrated q = σ((ℓ1 − ℓ2)/T). ``literal``: (1 + Y(τ1) − Y(τ2)) / 2,
        the soft label that eq. 6 amounts to (docs/method.md).
        """
        l1, l2 = self.pair_logits(pairs)
        if self.label_form == "literal":
            return (1.0 + _sigmoid(l1) - _sigmoid(l2)) / 2.0
        return _sigmoid((l1 - l2) / self.temperature)

    def oracle_accuracy(self, pairs: list[tuple[Segment, Segment]]) -> float:
        """GAN-test: share of pairs ordered as the true return orders them (ties left out)."""
        l1, l2 = self.pair_logits(pairs)
        return oracle_agreement(pairs, l1 > l2)

    # --- training ------------------------------------------------------------------------
    def fit(
        self,
        data: LabeledPairs,
        rng: np.random.Generator,
        max_epochs: int = 400,
        batch_size: int = 32,
        heldout_fraction: float = 0.2,
        patience: int = 40,
    ) -> DiscriminatorFit:
        """Fit eq. 1 on human-labelled pairs (ties left out), warm-starting from the last fit.

        A share of the pairs is held out: it early-stops training, calibrates T and gives the
        held-out accuracy that decides whether the discriminator may answer for the person.
        """
        decided = np.flatnonzero(data.p != 0.5)
        if len(decided) < 2:
            raise ValueError("the discriminator needs at least two decided human labels to fit")
        order = rng.permutation(decided)
        n_held = max(1, int(round(heldout_fraction * len(order)))) if len(order) >= 5 else 0
        held, train = order[:n_held], order[n_held:]
        t = {
            k: torch.as_tensor(getattr(data, k), dtype=torch.float32, device=self.device)
            for k in ("obs1", "act1", "obs2", "act2", "p")
        }
        watch = held if n_held else train
        best, best_state, best_epoch, epochs = np.inf, None, -1, 0
        for epoch in range(max_epochs):
            epochs = epoch + 1
            self.net.train()
            perm = rng.permutation(train)
            for start in range(0, len(perm), batch_size):
                idx = torch.as_tensor(perm[start : start + batch_size], device=self.device)
                loss = discriminator_loss(self._logit_pair(t, idx), t["p"][idx])
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
            watch_loss = self._pairwise_nll(t, watch, temperature=1.0)
            if watch_loss < best - 1e-4:
                best, best_epoch = watch_loss, epoch
                best_state = {k: v.clone() for k, v in self.net.state_dict().items()}
            elif epoch - best_epoch >= patience:
                break
        if best_state is not None:
            self.net.load_state_dict(best_state)
        self.temperature = self._calibrate(t, held) if n_held >= 5 else 1.0
        self.fitted = True
        return DiscriminatorFit(
            train_accuracy=self._accuracy(t, train),
            heldout_accuracy=self._accuracy(t, held) if n_held else float("nan"),
            temperature=self.temperature,
            num_labels=len(decided),
            num_heldout=n_held,
            epochs=epochs,
        )

    def _logit_pair(
        self, t: dict[str, torch.Tensor], idx: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return (
            self.logits(t["obs1"][idx], t["act1"][idx]),
            self.logits(t["obs2"][idx], t["act2"][idx]),
        )

    @torch.no_grad()
    def _pairwise_nll(
        self, t: dict[str, torch.Tensor], idx: np.ndarray, temperature: float
    ) -> float:
        self.net.eval()
        i = torch.as_tensor(idx, device=self.device)
        l1, l2 = self._logit_pair(t, i)
        return float(F.binary_cross_entropy_with_logits((l1 - l2) / temperature, t["p"][i]))

    @torch.no_grad()
    def _accuracy(self, t: dict[str, torch.Tensor], idx: np.ndarray) -> float:
        if len(idx) == 0:
            return float("nan")
        self.net.eval()
        i = torch.as_tensor(idx, device=self.device)
        l1, l2 = self._logit_pair(t, i)
        return float(((l1 > l2) == (t["p"][i] > 0.5)).float().mean())

    def _calibrate(self, t: dict[str, torch.Tensor], held: np.ndarray) -> float:
        """Temperature with the lowest held-out pairwise NLL (a grid: one parameter).

        The held-out labels are smoothed by ``CALIBRATION_SMOOTHING`` (people make mistakes):
        with a handful of held-out pairs all answered right, the unsmoothed NLL would drive T
        to zero and make every answer look certain.
        """
        i = torch.as_tensor(held, device=self.device)
        with torch.no_grad():
            self.net.eval()
            l1, l2 = self._logit_pair(t, i)
        eps = CALIBRATION_SMOOTHING
        target = t["p"][i] * (1 - 2 * eps) + eps
        losses = [
            float(F.binary_cross_entropy_with_logits((l1 - l2) / float(T), target))
            for T in _TEMPERATURES
        ]
        return float(_TEMPERATURES[int(np.argmin(losses))])

    def confident_contradictions(
        self, data: LabeledPairs, threshold: float = 0.9
    ) -> list[tuple[int, float, float]]:
        """Human labels the calibrated discriminator confidently contradicts.

        Returns ``(query_id, label, q)`` for decided labels where q ≥ ``threshold`` against a
        label of 0, or q ≤ 1 − ``threshold`` against a label of 1: likely mistakes (the paper's
        "fatigue" remark).
        """
        if len(data) == 0:
            return []
        t = {
            k: torch.as_tensor(getattr(data, k), dtype=torch.float32, device=self.device)
            for k in ("obs1", "act1", "obs2", "act2")
        }
        with torch.no_grad():
            self.net.eval()
            l1 = self.logits(t["obs1"], t["act1"]).cpu().numpy()
            l2 = self.logits(t["obs2"], t["act2"]).cpu().numpy()
        q = _sigmoid((l1 - l2) / self.temperature)
        bad = ((data.p == 0.0) & (q >= threshold)) | ((data.p == 1.0) & (q <= 1 - threshold))
        return [
            (int(data.query_ids[i]), float(data.p[i]), float(q[i])) for i in np.flatnonzero(bad)
        ]

    def state_dict(self) -> dict[str, object]:
        return {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "temperature": self.temperature,
            "fitted": self.fitted,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.net.load_state_dict(state["net"])  # type: ignore[arg-type]
        self.optimizer.load_state_dict(state["optimizer"])  # type: ignore[arg-type]
        self.temperature = float(state["temperature"])  # type: ignore[arg-type]
        self.fitted = bool(state["fitted"])


def discriminator_loss(logits: tuple[torch.Tensor, torch.Tensor], p: torch.Tensor) -> torch.Tensor:
    """Eq. 1 as a loss: −E_{D_p} log Y(τ) − E_{D_np} log(1 − Y(τ)).

    For each decided pair, the preferred segment (first if p = 1, second if p = 0) is a
    positive and the other a negative; both terms are means over the batch's segments.
    """
    l1, l2 = logits
    first_preferred = (p > 0.5).float()
    targets = torch.cat([first_preferred, 1.0 - first_preferred])
    return F.binary_cross_entropy_with_logits(torch.cat([l1, l2]), targets)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -50, 50)))
