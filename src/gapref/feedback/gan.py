"""The discriminator's side of a feedback round (the paper's C1 and C2).

Before trust the person's batches train the discriminator (eq. 1); once the router trusts it,
it answers the round's confident queries in the person's place, the person audits some of
its answers, and a drift alarm brings a fresh human batch that fine-tunes it (the paper's
word; each fit starts from a fresh network, :meth:`Discriminator.fit`). Every fit also
flags the person's labels the discriminator confidently contradicts (``flagged_labels.json``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from gapref.metrics import (
    GAN_ANSWERED_ACCURACY,
    GAN_AUDIT_AGREEMENT,
    GAN_DISAGREEMENT,
    GAN_DISAGREEMENT_ACCURACY,
    GAN_FINETUNE,
    GAN_FLAGGED,
    GAN_HUMAN_ASKED,
    GAN_ORACLE_ACCURACY,
    GAN_PROSPECTIVE,
    GAN_PROSPECTIVE_LABELS,
    GAN_REWARD_ON_ANSWERED,
)
from gapref.rundir import RunDir
from gapref.segments import Pair
from gapref.types import HUMAN_SOURCES, Label, oracle_agreement

if TYPE_CHECKING:
    from gapref.feedback.round import FeedbackLoop
    from gapref.learn.discriminator import Discriminator

_NO_ANSWERS: dict[str, float] = {
    GAN_ANSWERED_ACCURACY: float("nan"),
    GAN_REWARD_ON_ANSWERED: float("nan"),
    GAN_DISAGREEMENT: float("nan"),
    GAN_DISAGREEMENT_ACCURACY: float("nan"),
}


def gan_round(loop: FeedbackLoop) -> tuple[dict[str, float | int | bool], list[Pair]]:
    """Who answers this round (module docstring); its metrics and the fresh pairs of its
    GAN-test."""
    disc, router = loop.discriminator, loop.router
    assert disc is not None and router is not None
    human_before, finetune, coverage = router.human_used, False, float("nan")
    heldout, answers = float("nan"), dict(_NO_ANSWERS)
    prospective: tuple[float, int] = (float("nan"), 0)

    # The person trains the discriminator until it is trusted (C1, eq. 1).
    if not router.trusted:
        n = router.human_batch_size(first=not disc.fitted, round_index=loop.round_index)
        if n > 0:
            batch = loop.select_pairs(n)
            prospective = prospective_agreement(disc, batch, loop.ask_teacher(batch))
            heldout = fit_discriminator(loop)

    # The discriminator answers in the person's place (C2); audits watch it.
    if router.trusted:
        wanted = min(loop.config.labels_per_round, loop.config.label_budget - loop.labels_used)
        pairs = loop.select_pairs(wanted)
        q = disc.label_probability(pairs)
        # The reward model's order of the round's pairs, before it learns from the answers:
        # for --audit-pairs disagreement and the answers' diagnostics.
        reward_first = None
        if loop.reward_model.fitted:
            reward_first = loop.reward_model.pair_probabilities(pairs).mean(0) > 0.5
        routing = router.route(q, reward_first)
        coverage = len(routing.machine) / max(len(pairs), 1)
        answered, answered_q = [pairs[i] for i in routing.machine], q[routing.machine]
        answers = answer_diagnostics(
            answered, answered_q, None if reward_first is None else reward_first[routing.machine]
        )
        loop.ask_discriminator(answered, answered_q)
        loop.ask_teacher([pairs[i] for i in routing.human])
        audits = loop.ask_teacher([pairs[i] for i in routing.audits])
        if router.record_audits(answer_probabilities(audits), q[routing.audits]):
            # Agreement fell: a fresh human batch fine-tunes the discriminator.
            fresh_batch = router.human_batch_size(first=False)
            batch = loop.select_pairs(fresh_batch)
            prospective = prospective_agreement(disc, batch, loop.ask_teacher(batch))
            router.finetuned()
            # Fine-tune on the recent answers (the fresh batch and the audits that raised
            # the alarm): if the person changed their mind, older labels say otherwise.
            heldout = fit_discriminator(loop, recent=fresh_batch + router.config.audit_window)
            if not router.trusted:
                # The recent answers alone do not make a trustworthy discriminator (too
                # few, or the alarm was noise): fit on every human answer instead.
                heldout = fit_discriminator(loop)
            finetune = True

    fresh = loop.fresh_pairs()
    return {
        GAN_ORACLE_ACCURACY: disc.oracle_accuracy(fresh) if disc.fitted else float("nan"),
        "gan/heldout_accuracy": heldout,
        GAN_PROSPECTIVE: prospective[0],
        GAN_PROSPECTIVE_LABELS: prospective[1],
        GAN_AUDIT_AGREEMENT: router.agreement,
        "gan/drift_statistic": router.drift.statistic,
        "gan/coverage": coverage,
        "gan/trusted": router.trusted,
        GAN_HUMAN_ASKED: router.human_used - human_before,
        GAN_FINETUNE: finetune,
        GAN_FLAGGED: len(loop.flagged),
        "gan/temperature": disc.temperature,
        **answers,
    }, fresh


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


def fit_discriminator(loop: FeedbackLoop, recent: int | None = None) -> float:
    """Fit on the human labels (the ``recent`` newest only, for a fine-tune); judge trust;
    flag the person's labels it confidently contradicts."""
    disc, router = loop.discriminator, loop.router
    assert disc is not None and router is not None
    human = loop.store.labeled_pairs(HUMAN_SOURCES)
    train = human if recent is None else human.newest(recent)
    if int(np.sum(train.p != 0.5)) < 2:
        return float("nan")
    fit = disc.fit(train, loop.rng)
    router.record_fit(fit.heldout_accuracy)
    contradicted = disc.confident_contradictions(human, loop.config.flag_threshold)
    loop.flagged = tuple(query_id for query_id, _, _ in contradicted)
    if loop.run_dir is not None:
        sources = dict(zip(human.query_ids.tolist(), human.sources.tolist(), strict=True))
        RunDir(loop.run_dir).write_flagged_labels(
            [
                {"query_id": qid, "label": p, "discriminator": q, "source": sources[qid]}
                for qid, p, q in contradicted
            ]
        )
    return fit.heldout_accuracy
