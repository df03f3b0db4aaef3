"""The reward model's settings (:class:`RewardModelConfig`, the CLI's ``--reward-*`` flags)
and what one fit reports (:class:`FitResult`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, ClassVar

import tyro

from gapref.checks import AT_LEAST_ZERO, POSITIVE, Range
from gapref.metrics import DENOISE_DROPPED, DENOISE_FLIPPED, DYNAMICS_LOSS, VAL_ACCURACY
from gapref.preference.denoise import Selection


@dataclass(frozen=True)
class RewardModelConfig:
    """The reward model r̂ (an ensemble): its sizes, optimiser and fit schedule, and SURF's
    semi-supervised knobs."""

    ensemble_size: Annotated[int, tyro.conf.arg(name="reward_ensemble")] = 3
    """Members of the ensemble, each an MLP r̂_i(s, a) fitted on its own shuffle of the labels."""
    hidden: Annotated[tuple[int, ...], tyro.conf.arg(name="reward_hidden")] = (256, 256)
    """Hidden layer sizes of each member (PEBBLE's and SURF's size; --nets paper: 64 64)."""
    lr: Annotated[float, tyro.conf.arg(name="reward_lr")] = 3e-4
    """Adam learning rate of the reward model."""
    max_epochs: Annotated[int, tyro.conf.arg(name="reward_epochs")] = 100
    """Most epochs per reward fit (early stopping on held-out labels usually ends sooner)."""
    batch_size: Annotated[int, tyro.conf.arg(name="reward_batch")] = 64
    """Labeled pairs per reward-model minibatch (per member)."""
    val_fraction: Annotated[float, tyro.conf.arg(name="reward_val_fraction")] = 0.1
    """Share of the labels held out to early-stop the reward fit on (none below 10 labels: all
    are trained on and the training loss is watched)."""
    patience: Annotated[int, tyro.conf.arg(name="reward_patience")] = 10
    """A reward fit stops after this many epochs without a lower held-out loss."""
    min_updates: Annotated[int, tyro.conf.arg(name="reward_min_updates")] = 0
    """Minibatch steps (per member) a reward fit takes before its held-out loss may stop it
    or choose its parameters (max --reward-epochs still bounds it). On ~30 held-out labels
    that loss can favour a near-untrained r̂ (every prediction near 1/2) over one that orders
    the pairs but is sure of a few wrong ones: of ten first fits on 345 clean Reacher-v5
    labels one kept its third epoch (training accuracy 0.76, fresh pairs 0.68; 0.77 with 500
    updates first), and over the ten fresh pairs were ordered 0.771 ± 0.040 against 0.799 ±
    0.019 (docs/experiments/reward-inputs.md). 0: the held-out loss judges from the start."""
    crop_min: Annotated[float, tyro.conf.arg(name="temporal_crop")] = 1.0
    """SURF's temporal cropping: labeled pairs are compared on windows of one random length in
    [this x H, H], each segment's window at a random start, in (0, 1] (1: whole segments;
    surf 0.9)."""
    augmentations: Annotated[int, tyro.conf.arg(name="reward_augmentations")] = 1
    """QPA's data augmentation (Hu et al. 2024): each epoch of a reward fit walks this many
    copies of every labeled pair, each compared on its own temporal crop (--temporal-crop
    below 1), so a few labels give many views of what made one segment the better (QPA: 20).
    1: each pair once an epoch."""
    pseudo_threshold: Annotated[float | None, tyro.conf.arg(name="pseudo_label_threshold")] = None
    """SURF's pseudo-labels: a member fits unlabeled pairs it is at least this sure of either
    way, in [0.5, 1] (None: off; surf 0.99)."""
    pseudo_weight: Annotated[float, tyro.conf.arg(name="pseudo_label_weight")] = 1.0
    """Weight of the pseudo-labeled cross-entropy beside the labeled one (SURF's lambda)."""
    unlabeled_ratio: int = 4
    """Unlabeled pairs per labeled pair in a reward-model minibatch (SURF's mu)."""
    label_noise: Annotated[float, tyro.conf.arg(name="reward_label_noise")] = 0.0
    """Share of the labels the reward fit assumes were answered at random, in [0, 1):
    P̂ = (1 - this) sigma(R1 - R2) + this/2 (Christiano et al. 2017 assume 0.1), so a few
    slips cannot drag r̂ far. 0: plain Bradley-Terry (eq. 5)."""
    denoise: Annotated[str, tyro.conf.arg(name="reward_denoise")] = "none"
    """none; rime: before each fit after the first, labels the ensemble as it stands
    contradicts past a moving threshold sit the fit out and those it is near-certain are wrong
    are trained on flipped (RIME, Cheng et al. 2024); or out-of-fold: labels that ensembles
    fitted on the other labels (5 folds, twice) give their answer under 0.1 sit the fit out,
    at 10 extra fits a fit (gapref.preference.denoise). The store keeps every answer; each fit
    judges them all again."""
    warm_start: Annotated[int, tyro.conf.arg(name="reward_warm_start")] = 0
    """RIME's warm start (Cheng et al. 2024), with PEBBLE's pre-training (--pretrain-steps):
    when it ends, r̂ takes this many Adam steps (minibatches of 256 per member) toward the
    pre-training's intrinsic reward of every stored transition, scaled into [-1, 1], and the
    critics, which learned that reward's value, are kept instead of reset, so the first
    preference fit starts from a reward the critics already know. 0: off (the critics are
    reset, as PEBBLE does)."""
    input_norm: Annotated[bool, tyro.conf.arg(name="reward_input_norm")] = True
    """Standardise each input (observation and action entry) by its mean and standard
    deviation over the labeled segments, set again at every fit. Without it the largest raw
    features drown the rest: Reacher's joint velocities (std ~8) next to the fingertip-target
    vector its reward reads (std ~0.15) left 175 clean labels ordering 0.76 of fresh pairs
    (docs/experiments/reward-inputs.md). --no-reward-input-norm: raw inputs, as before."""

    dynamics_steps: Annotated[int, tyro.conf.arg(name="reward_dynamics_steps")] = 0
    """REED (Metcalf et al. 2023): before every fit, each member's hidden layers take this
    many Adam steps (128 stored transitions per member each, labeled or not) toward
    predicting their own embedding of the next state from (s, a), so the preference fit
    starts from layers that encode the dynamics (gapref.preference.dynamics). 0: off; reed:
    1000."""

    exploration_bonus: float = 0.0
    """RUNE's exploration (Liang et al. 2022), its beta_0: the learner's reward adds beta times
    the ensemble's disagreement (the std of its members, each standardised over the buffer,
    less that std's mean there), so the policy seeks what the labels leave open;
    beta = this x (1 - exploration_decay)^(env steps). 0: off. A transition keeps the beta
    of when it was last given a reward (stored, or relabelled after a fit)."""
    exploration_decay: float = 1e-5
    """RUNE's rho: beta's decay per env step, in [0, 1) (1e-5: to 37% of beta_0 at 100k
    steps)."""
    pessimism: Annotated[float, tyro.conf.arg(name="reward_pessimism")] = 0.0
    """The learner's reward less this many times the ensemble's disagreement (RUNE's term
    with the other sign, and no decay): where the labels leave r̂ unsure, as on states no
    labeled segment came near, the policy is paid less, so it climbs where r̂ is known rather
    than where r̂ is wrong. Centred as RUNE's term is: it moves no reward's mean over the
    buffer. 0: off."""

    RANGES: ClassVar[dict[str, Range]] = {
        "exploration_bonus": AT_LEAST_ZERO,
        "pessimism": AT_LEAST_ZERO,
        "exploration_decay": Range(0.0, 1.0, high_in=False),
        "crop_min": Range(0.0, 1.0, low_in=False),
        "val_fraction": Range(0.0, 1.0, high_in=False),
        "pseudo_threshold": Range(0.5, 1.0),
        "label_noise": Range(0.0, 1.0, high_in=False),
        "lr": POSITIVE,
        "pseudo_weight": AT_LEAST_ZERO,
        "max_epochs": POSITIVE,
        "batch_size": POSITIVE,
        "patience": POSITIVE,
        "min_updates": AT_LEAST_ZERO,
        "warm_start": AT_LEAST_ZERO,
        "dynamics_steps": AT_LEAST_ZERO,
        "ensemble_size": POSITIVE,
        "unlabeled_ratio": POSITIVE,
        "augmentations": POSITIVE,
    }
    """What each number accepts (gapref.checks)."""

    @property
    def uses_spread(self) -> bool:
        """Whether the learner's reward reads the members' disagreement (RUNE or pessimism)."""
        return self.exploration_bonus > 0.0 or self.pessimism > 0.0

    def bonus_at(self, env_steps: int) -> float:
        """The weight of the members' disagreement in the learner's reward after
        ``env_steps`` env steps: RUNE's decaying beta, less --reward-pessimism (0: neither)."""
        beta = 0.0
        if self.exploration_bonus != 0.0:
            beta = self.exploration_bonus * (1.0 - self.exploration_decay) ** env_steps
        return beta - self.pessimism


@dataclass(frozen=True)
class FitResult:
    """What one reward fit did."""

    loss: float
    train_accuracy: float
    val_accuracy: float
    epochs: int
    num_labels: int
    selection: Selection | None = None
    """Which labels the fit trusted, flipped and left out (``--reward-denoise``), by index into
    the data it was given; None when every label was trained on as given."""
    dynamics_loss: float | None = None
    """REED's loss at the end of the steps before this fit (None: off)."""

    def metrics(self) -> dict[str, float]:
        out = {
            "reward/loss": self.loss,
            "reward/train_accuracy": self.train_accuracy,
            VAL_ACCURACY: self.val_accuracy,
            "reward/epochs": float(self.epochs),
            "reward/num_labels": float(self.num_labels),
        }
        if self.dynamics_loss is not None:
            out[DYNAMICS_LOSS] = self.dynamics_loss
        if self.selection is not None:
            out |= {
                DENOISE_DROPPED: float(len(self.selection.dropped)),
                DENOISE_FLIPPED: float(len(self.selection.flipped)),
                "denoise/threshold": self.selection.threshold,
            }
        return out
