"""The discriminator's side of a feedback round (the paper's C1 and C2).

Before trust the person's batches train the discriminator (eq. 1); once the router trusts it,
it answers the round's confident queries in the person's place, the person audits some of
its answers, and a drift alarm brings a fresh human batch that fine-tunes it (the paper's
word; each fit starts from a fresh network, :meth:`Discriminator.fit`). Every fit also
flags the person's labels the discriminator confidently contradicts.

:class:`GanAssistant` is what the round (:mod:`gapref.feedback.round`) asks of this side: how
many pairs the person should label now, who answers a batch of pairs, whether audits call for
a fine-tune, a fit on the person's labels; it reads no store and asks no teacher itself, so
the round stays one walk, top to bottom, in ``FeedbackLoop.run_round``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gapref.data.segments import Pair
from gapref.feedback.router import LabelerRouter
from gapref.metrics import (
    GAN_ANSWERED_ACCURACY,
    GAN_AUDIT_AGREEMENT,
    GAN_COVERAGE,
    GAN_DISAGREEMENT,
    GAN_DISAGREEMENT_ACCURACY,
    GAN_DRIFT,
    GAN_FINETUNE,
    GAN_FLAGGED,
    GAN_HELDOUT,
    GAN_HUMAN_ASKED,
    GAN_ORACLE_ACCURACY,
    GAN_PROSPECTIVE,
    GAN_PROSPECTIVE_LABELS,
    GAN_REWARD_ON_ANSWERED,
    GAN_TEMPERATURE,
    GAN_TRUSTED,
)
from gapref.preference.discriminator import Discriminator
from gapref.types import Label, LabeledPairs, oracle_agreement

_NO_ANSWERS: dict[str, float] = {
    GAN_ANSWERED_ACCURACY: float("nan"),
    GAN_REWARD_ON_ANSWERED: float("nan"),
    GAN_DISAGREEMENT: float("nan"),
    GAN_DISAGREEMENT_ACCURACY: float("nan"),
}


@dataclass
class Routed:
    """Who answers a trusted round's pairs: the discriminator's confident answers ``q``
    to ``machine``, the unsure pairs ``human`` for the person, and ``audits``, some of the
    discriminator's answered pairs that the person answers as well."""

    machine: list[Pair]
    q: np.ndarray
    human: list[Pair]
    audits: list[Pair]
    audit_q: np.ndarray


@dataclass
class _RoundNotes:
    """What one round did on this side, for its metrics row."""

    human_before: int = 0
    heldout: float = float("nan")
    prospective: tuple[float, int] = (float("nan"), 0)
    coverage: float = float("nan")
    finetune: bool = False
    answers: dict[str, float] = field(default_factory=lambda: dict(_NO_ANSWERS))


@dataclass
class GanAssistant:
    """The discriminator and its router, as a feedback round uses them.

    ``flagged``: query ids of the person's labels the last fit confidently contradicts (they
    are weighted by ``--flagged-weight`` in the reward fit).
    """

    discriminator: Discriminator
    router: LabelerRouter
    flag_threshold: float
    rng: np.random.Generator
    flagged: tuple[int, ...] = ()
    _notes: _RoundNotes = field(default_factory=_RoundNotes)

    @property
    def trusted(self) -> bool:
        return self.router.trusted

    def start_round(self) -> None:
        self._notes = _RoundNotes(human_before=self.router.human_used)

    def person_batch(self, round_index: int) -> int:
        """Pairs the person labels now to train the discriminator: before trust only (C1)."""
        if self.router.trusted:
            return 0
        disc = self.discriminator
        return self.router.human_batch_size(first=not disc.fitted, round_index=round_index)

    def heard_person(self, pairs: list[Pair], labels: list[Label]) -> None:
        """The person answered a batch meant for the discriminator: score it before the fit."""
        self._notes.prospective = prospective_agreement(self.discriminator, pairs, labels)

    def route(self, pairs: list[Pair], reward_first: np.ndarray | None) -> Routed:
        """Split a trusted round's ``pairs`` among the labelers (C2). ``reward_first``
        ``[N]`` (bool): where the reward model, before it learns from the answers, prefers
        the first segment (None before its first fit): for ``--audit-pairs disagreement`` and
        the answers' diagnostics."""
        q = self.discriminator.label_probability(pairs)
        routing = self.router.route(q, reward_first)
        self._notes.coverage = len(routing.machine) / max(len(pairs), 1)
        machine = [pairs[i] for i in routing.machine]
        self._notes.answers = answer_diagnostics(
            machine,
            q[routing.machine],
            None if reward_first is None else reward_first[routing.machine],
        )
        return Routed(
            machine=machine,
            q=q[routing.machine],
            human=[pairs[i] for i in routing.human],
            audits=[pairs[i] for i in routing.audits],
            audit_q=q[routing.audits],
        )

    def audited(self, routed: Routed, audits: list[Label]) -> int | None:
        """Record the person's audits; the size of the fresh human batch that fine-tunes the
        discriminator when agreement fell, else None."""
        if not self.router.record_audits(answer_probabilities(audits), routed.audit_q):
            return None
        return self.router.human_batch_size(first=False)

    def finetuned(self) -> None:
        """A fine-tune's batch was asked: the router measures agreement afresh."""
        self.router.finetuned()
        self._notes.finetune = True

    def fit(self, human: LabeledPairs, recent: int | None = None) -> list[dict[str, object]] | None:
        """Fit on the person's labels ``human`` (the ``recent`` newest only, for a
        fine-tune) and judge trust. Returns the person's labels the fit confidently
        contradicts, as rows for ``flagged_labels.json``; None when there were too few
        decided labels to fit on (nothing changes)."""
        train = human if recent is None else human.newest(recent)
        if int(np.sum(train.p != 0.5)) < 2:
            self._notes.heldout = float("nan")
            return None
        fit = self.discriminator.fit(train, self.rng)
        self.router.record_fit(fit.heldout_accuracy)
        self._notes.heldout = fit.heldout_accuracy
        contradicted = self.discriminator.confident_contradictions(human, self.flag_threshold)
        self.flagged = tuple(query_id for query_id, _, _ in contradicted)
        sources = dict(zip(human.query_ids.tolist(), human.sources.tolist(), strict=True))
        return [
            {"query_id": qid, "label": p, "discriminator": q, "source": sources[qid]}
            for qid, p, q in contradicted
        ]

    def metrics(self, fresh: list[Pair]) -> dict[str, float | int | bool]:
        """The round's metrics row; ``fresh``: pairs for the GAN-test (the oracle reads them)."""
        disc, router, notes = self.discriminator, self.router, self._notes
        return {
            GAN_ORACLE_ACCURACY: disc.oracle_accuracy(fresh) if disc.fitted else float("nan"),
            GAN_HELDOUT: notes.heldout,
            GAN_PROSPECTIVE: notes.prospective[0],
            GAN_PROSPECTIVE_LABELS: notes.prospective[1],
            GAN_AUDIT_AGREEMENT: router.agreement,
            GAN_DRIFT: router.drift.statistic,
            GAN_COVERAGE: notes.coverage,
            GAN_TRUSTED: router.trusted,
            GAN_HUMAN_ASKED: router.human_used - notes.human_before,
            GAN_FINETUNE: notes.finetune,
            GAN_FLAGGED: len(self.flagged),
            GAN_TEMPERATURE: disc.temperature,
            **notes.answers,
        }


def answer_probabilities(labels: list[Label]) -> np.ndarray:
    """The person's answers as P(first preferred) ``[N]``, NaN for "can't compare"."""
    return np.array([np.nan if label.p is None else label.p for label in labels])


def prospective_agreement(
    disc: Discriminator, pairs: list[Pair], labels: list[Label]
) -> tuple[float, int]:
    """The share of the person's new answers ``labels`` to ``pairs`` that the discriminator,
    before it fits on them, orders as the person did, and how many decided answers ("equal"
    and "can't compare" carry no order) that share is over. Unlike the cross-validated
    accuracy, these pairs come from the policy's recent states, the ones it will be asked
    about, and unlike the GAN-test it needs no oracle. ``(nan, 0)`` before its first fit or
    when no answer is decided."""
    if not disc.fitted or not labels:
        return float("nan"), 0
    p = answer_probabilities(labels)
    decided = np.flatnonzero(np.isfinite(p) & (p != 0.5))
    if len(decided) == 0:
        return float("nan"), 0
    q = disc.label_probability([pairs[i] for i in decided])
    return float(np.mean((q > 0.5) == (p[decided] > 0.5))), len(decided)


def answer_diagnostics(
    pairs: list[Pair], q: np.ndarray, believes_first: np.ndarray | None
) -> dict[str, float]:
    """Evaluation only (the true return; nothing here feeds training): what the
    discriminator's answers ``q`` ``[N]`` to ``pairs`` can teach the reward model, whose
    order of the same pairs before it learns from them is ``believes_first`` ``[N]`` (bool:
    it prefers the first segment; None before its first fit).

    ``gan/answered_accuracy``: the share of its answers that order the pair as the true
    return does (the GAN-test counts every fresh pair; this, the ones it labeled).
    ``gan/reward_model_on_answered``: the same for the reward model as it stands before this
    round's fit. ``gan/disagreement``: the share of answers whose winner differs from the
    reward model's, the only answers that can change what it orders; and
    ``gan/disagreement_accuracy``: how often the discriminator is right on those. Under 1/2,
    its labels teach the reward model the wrong order where they teach anything. NaN where
    there is nothing to measure (no answers, the reward model not yet fitted, no
    disagreement).
    """
    if not pairs:
        return dict(_NO_ANSWERS)
    says_first = q > 0.5
    out = _NO_ANSWERS | {GAN_ANSWERED_ACCURACY: oracle_agreement(pairs, says_first)}
    if believes_first is None:
        return out
    differ = np.flatnonzero(says_first != believes_first)
    out[GAN_REWARD_ON_ANSWERED] = oracle_agreement(pairs, believes_first)
    out[GAN_DISAGREEMENT] = len(differ) / len(pairs)
    if len(differ):
        out[GAN_DISAGREEMENT_ACCURACY] = oracle_agreement(
            [pairs[i] for i in differ], says_first[differ]
        )
    return out
