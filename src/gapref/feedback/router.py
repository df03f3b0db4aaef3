"""Who labels each query, and when the discriminator may answer for the person.

The :class:`LabelerRouter` holds the trust state of the GAN-assisted methods:

1. **Before trust** every query goes to the person: ``labels_initial`` first, then
   ``retry_size`` a round; after each human batch the discriminator is refitted, and it is
   trusted once its cross-validated accuracy on the person's pairs reaches ``trust_accuracy``.
2. **After trust** the discriminator answers the round's queries where its calibrated
   probability is confident (``q ≥ confidence`` or ``q ≤ 1 − confidence``); pairs it is unsure
   of go to the person (at most ``unsure_to_human`` a round, within the human budget) instead
   of being guessed, and the rest are dropped.
3. **Audits**: each round ``audits_per_round`` of the discriminator's answers, its most
   confident ones, are also asked of the person. Their agreement over the last
   ``audit_window`` audits is the GAN-test figure when no oracle exists (paper Fig. 3). A
   sequential test watches them (:class:`DriftDetector`, a CUSUM); when it fires, a fresh
   human batch of ``finetune_size`` refits the discriminator on the recent answers, and trust
   is judged again. Why the most confident: a confident answer the person contradicts weighs
   most in the test, and a confident wrong answer is what misleads the reward model most (an
   unsure one is a soft label near 1/2); ``DriftDetector`` has the measured rates.
4. **A reserve**: ``audit_reserve`` of the person's budget is kept for audits and fine-tunes
   after trust; the batches that train the discriminator towards trust never spend it. When
   the run's number of rounds is known, the reserve shrinks to what the rounds left can use
   (their audits and one fine-tune), so a discriminator never trusted still lets the person
   spend the budget on the reward model.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Annotated, ClassVar

import numpy as np
import tyro

from gapref.checks import AT_LEAST_ZERO, FRACTION, POSITIVE, Range


@dataclass(frozen=True)
class RouterConfig:
    """The trust-and-audit policy of the GAN-assisted methods (gan-50, gan-175)."""

    trust_accuracy: float = 0.7
    """Held-out accuracy on human pairs the discriminator needs before it answers for the
    person, in [0, 1]."""
    confidence: Annotated[float, tyro.conf.arg(name="gan_confidence")] = 0.7
    """The discriminator answers a pair only when its q >= this or q <= 1 - this, in [0.5, 1]."""
    unsure_to_human: int = 0
    """Most pairs a round the discriminator is unsure of that go to the person instead (0:
    gan-50's budget of 100 is spent on audits and fine-tunes)."""
    audits_per_round: int = 4
    """Pairs a round answered by both the discriminator and the person, to audit it (its most
    confident answers)."""
    audit_pairs: str = "confident"
    """Which of its answers the person audits: confident (its most confident) or
    disagreement (first those it orders otherwise than the reward model does, the only
    answers that change what the reward model learns, where the person's label teaches the
    reward model too; most confident first, then the most confident of the rest)."""
    audit_window: int = 10
    """Audits over which the person's agreement with the discriminator is reported
    (gan/audit_agreement)."""
    drift_threshold: float = 4.0
    """The audits' drift test (a CUSUM of log-likelihood ratios, docs/method.md) fires a
    fine-tune when it exceeds this: lower catches drift sooner and raises more false alarms."""
    person_mistake_rate: float = 0.1
    """How often the drift test assumes the person contradicts their own preference, in
    [0, 0.5)."""
    audit_reserve: float = 0.4
    """Share of --human-budget kept for audits and fine-tunes after trust, in [0, 1]: the
    batches that train the discriminator towards trust never spend it."""
    finetune_size: int = 15
    """Human labels asked for a fine-tune after a drift alarm."""
    retry_size: int = 5
    """Human labels a round before trust, after the first batch (human-100's pace); 0: none."""

    RANGES: ClassVar[dict[str, Range]] = {
        "trust_accuracy": FRACTION,
        "audit_reserve": FRACTION,
        "person_mistake_rate": Range(
            0.0, 0.5, high_in=False, hint="at 0.5 a person's answers say nothing"
        ),
        "confidence": Range(0.5, 1.0),
        "drift_threshold": POSITIVE,
        "unsure_to_human": AT_LEAST_ZERO,
        "audits_per_round": AT_LEAST_ZERO,
        "retry_size": AT_LEAST_ZERO,
        "finetune_size": POSITIVE,
        "audit_window": POSITIVE,
    }
    """What each number accepts (gapref.checks)."""


#: The accepted --audit-pairs.
AUDIT_PAIRS = ("confident", "disagreement")


class DriftDetector:
    """A one-sided CUSUM (Page 1954) on audits: has the discriminator stopped knowing better
    than a coin what the person prefers?

    Under "no drift" an audited pair answered with confidence c = max(q, 1 − q) is agreed
    with by a person who slips with rate ε with probability p0 = c(1 − ε) + (1 − c)ε (the
    discriminator is calibrated: its temperature is fitted for it); under "drift", with
    probability 1/2. Each audit adds its log-likelihood ratio log(P_drift / P_no drift) to a
    sum kept at 0 or above; the test fires when the sum exceeds ``threshold``, and starts
    afresh. A disagreement on a confident pair weighs most; an agreement pulls the sum down.

    At the defaults (the 4 most confident answers audited a round, threshold 4, ε = 0.1),
    measured by simulation (``tests/test_router.py``; confidences uniform in [0.7, 1)): a
    person who flips preference is caught within 3 rounds ~100% of the time, a fall of the
    person's agreement to 1/2 within 3 rounds ~84% of the time, and a calibrated
    discriminator raises 2 or more false alarms in 20 rounds ~3.5% of the time. (Auditing half
    at its least sure and half at random, at threshold 3, caught the fall to 1/2 ~46% of the
    time: an audit at confidence 0.7 carries a tenth of the evidence of one at 0.95;
    ``benchmarks/audit_rules.py``.)
    """

    def __init__(self, threshold: float, mistake_rate: float) -> None:
        self.threshold, self.mistake_rate = threshold, mistake_rate
        self.statistic = 0.0

    def update(self, agree: bool, confidence: float) -> bool:
        """Add one audit; True when the test fires (the statistic is then reset)."""
        c = min(max(confidence, 0.5), 1.0 - 1e-6)
        eps = self.mistake_rate
        p0 = c * (1.0 - eps) + (1.0 - c) * eps
        ratio = 0.5 / p0 if agree else 0.5 / (1.0 - p0)
        self.statistic = max(0.0, self.statistic + math.log(ratio))
        if self.statistic > self.threshold:
            self.statistic = 0.0
            return True
        return False


@dataclass(frozen=True)
class Routing:
    """Indices into a round's selected pairs: who answers each."""

    machine: np.ndarray
    """Pairs the discriminator labels (confident)."""
    human: np.ndarray
    """Unsure pairs sent to the person."""
    audits: np.ndarray
    """A subset of ``machine`` that the person also answers."""
    dropped: np.ndarray
    """Unsure pairs nobody labels (over the per-round or human budget)."""


class LabelerRouter:
    """Trust, routing and audits for one run (see the module docstring)."""

    def __init__(
        self,
        config: RouterConfig,
        human_initial: int,
        human_budget: int,
        rounds: int | None = None,
    ) -> None:
        """``human_initial``: labels the person gives before the discriminator may answer
        (gan-50: 50); ``human_budget``: most labels asked of the person over the run
        (initial, retries, audits, unsure pairs, fine-tunes); ``rounds``: the run's feedback
        rounds, if known (the reserve then shrinks as they pass)."""
        self.config = config
        self.human_initial, self.human_budget, self.rounds = human_initial, human_budget, rounds
        # The audit reserve, in labels: never more than what the first batch leaves.
        self.reserve = min(
            int(round(config.audit_reserve * human_budget)), max(0, human_budget - human_initial)
        )
        self.trusted = False
        self.human_used = 0
        self.finetunes = 0
        self._audits: deque[bool] = deque(maxlen=config.audit_window)
        self.drift = DriftDetector(config.drift_threshold, config.person_mistake_rate)

    @property
    def human_left(self) -> int:
        return max(0, self.human_budget - self.human_used)

    def reserve_at(self, round_index: int) -> int:
        """Labels kept for audits and fine-tunes as round ``round_index`` (0-based) runs: the
        reserve, or less once the rounds left cannot use it all."""
        if self.rounds is None:
            return self.reserve
        left = max(0, self.rounds - round_index - 1)
        needed = left * self.config.audits_per_round + (self.config.finetune_size if left else 0)
        return min(self.reserve, needed)

    def human_batch_size(self, first: bool, round_index: int = 0) -> int:
        """Size of a human batch: the first, a retry before trust or a fine-tune after.

        Before trust (the first batch and its retries) the reserve is off limits."""
        if first:
            wanted = self.human_initial
        elif self.trusted or self.finetunes:
            wanted = self.config.finetune_size
        elif self.rounds is not None and round_index >= self.rounds - 1:
            wanted = self.human_left  # never trusted: the last round spends what is left
        else:
            wanted = self.config.retry_size
        left = self.human_left
        if not self.trusted and self.finetunes == 0:
            left = max(0, left - self.reserve_at(round_index))
        return min(wanted, left)

    def charge(self, n: int) -> None:
        """Count ``n`` labels asked of the person."""
        self.human_used += n

    def record_fit(self, heldout_accuracy: float) -> bool:
        """Judge trust from a fresh fit's held-out accuracy (NaN: too few labels to judge)."""
        self.trusted = bool(
            np.isfinite(heldout_accuracy) and heldout_accuracy >= self.config.trust_accuracy
        )
        return self.trusted

    def route(self, q: np.ndarray, reward_first: np.ndarray | None = None) -> Routing:
        """Split pairs with discriminator probabilities ``q`` ``[N]`` among the labelers.

        ``reward_first`` ``[N]`` (bool): where the reward model prefers the first segment;
        with ``audit_pairs="disagreement"`` the audits go first where the discriminator says
        otherwise (without it, or before the reward model's first fit, to the most
        confident)."""
        c = self.config.confidence
        confident = (q >= c) | (q <= 1 - c)
        machine = np.flatnonzero(confident)
        unsure = np.flatnonzero(~confident)
        # The most uncertain first: those are where a person's answer is worth most.
        unsure = unsure[np.argsort(np.abs(q[unsure] - 0.5), kind="stable")]
        # Audits come first: once the budget runs low, watching the discriminator is worth
        # more than a person's answer to one unsure pair. Its most confident answers: a
        # contradiction there is the strongest evidence of drift (class docstring).
        n_audits = min(len(machine), self.config.audits_per_round, self.human_left)
        n_human = min(len(unsure), self.config.unsure_to_human, self.human_left - n_audits)
        by_confidence = machine[np.argsort(-np.abs(q[machine] - 0.5), kind="stable")]
        if self.config.audit_pairs == "disagreement" and reward_first is not None:
            # Where its answer would change the reward model's order, first (a stable sort
            # keeps the confidence order within each group).
            agrees = (q[by_confidence] > 0.5) == reward_first[by_confidence]
            by_confidence = by_confidence[np.argsort(agrees, kind="stable")]
        audits = by_confidence[:n_audits]
        return Routing(
            machine=machine,
            human=unsure[:n_human],
            audits=np.sort(audits),
            dropped=unsure[n_human:],
        )

    def record_audits(self, human_p: np.ndarray, machine_q: np.ndarray) -> bool:
        """Add audits (the person's labels beside the discriminator's); True: fine-tune now.

        "Equal" and "can't compare" answers (p = 0.5 or NaN) carry no verdict and are skipped.
        """
        fired = False
        for p, q in zip(human_p, machine_q, strict=True):
            if np.isfinite(p) and p != 0.5:
                agree = bool((p > 0.5) == (q > 0.5))
                self._audits.append(agree)
                fired |= self.drift.update(agree, max(float(q), 1.0 - float(q)))
        return fired and self.human_left > 0

    def finetuned(self) -> None:
        """A fine-tune happened: its audits are history; agreement is measured afresh."""
        self.finetunes += 1
        self._audits.clear()
        self.drift.statistic = 0.0

    @property
    def agreement(self) -> float:
        """Share of recent audits where the person agreed with the discriminator (NaN: none)."""
        return float(np.mean(self._audits)) if self._audits else float("nan")

    def state_dict(self) -> dict[str, object]:
        return {
            "trusted": self.trusted,
            "human_used": self.human_used,
            "finetunes": self.finetunes,
            "audits": list(self._audits),
            "drift_statistic": self.drift.statistic,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.trusted = bool(state["trusted"])
        self.human_used = int(state["human_used"])  # type: ignore[call-overload]
        self.finetunes = int(state["finetunes"])  # type: ignore[call-overload]
        self._audits = deque(state["audits"], maxlen=self.config.audit_window)  # type: ignore[call-overload]
        self.drift.statistic = float(state.get("drift_statistic", 0.0))  # type: ignore[arg-type]
