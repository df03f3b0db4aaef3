"""Who labels each query, and when the discriminator may answer for the person.

The :class:`LabelerRouter` holds the trust state of the GAN-assisted methods:

1. **Before trust** every query goes to the person; after each human batch the discriminator
   is refitted, and it is trusted once its accuracy on held-out human pairs reaches
   ``trust_accuracy``.
2. **After trust** the discriminator answers the round's queries where its calibrated
   probability is confident (``q ≥ confidence`` or ``q ≤ 1 − confidence``); pairs it is unsure
   of go to the person (at most ``unsure_to_human`` a round, within the human budget) instead
   of being guessed, and the rest are dropped.
3. **Audits**: each round ``audits_per_round`` of the discriminator's pairs are also asked of
   the person, half of them where it is least sure, the rest at random among its answers.
   Their agreement over the last ``audit_window`` audits is the GAN-test figure when no
   oracle exists (paper Fig. 3). A sequential test watches them (:class:`DriftDetector`, a
   CUSUM); when it fires, a fresh human batch of ``finetune_size`` fine-tunes the
   discriminator on the recent answers, and trust is judged again.
4. **A reserve**: ``audit_reserve`` of the person's budget is kept for audits and fine-tunes
   after trust; the batches that train the discriminator towards trust never spend it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gapref.config import Schedule, TrainConfig
from gapref.learn.discriminator import Discriminator
from gapref.learn.reward_model import RewardModel
from gapref.metrics import (
    ABSORBING_REWARD,
    FEEDBACK_ROUND,
    GAN_AUDIT_AGREEMENT,
    GAN_FINETUNE,
    GAN_FLAGGED,
    GAN_HUMAN_ASKED,
    GAN_ORACLE_ACCURACY,
    HUMAN_SECONDS,
    LABELS_TOTAL,
    ORACLE_ACCURACY,
    NumericalError,
)
from gapref.replay import ReplayBuffer
from gapref.rundir import RunDir
from gapref.segments import Pair, QuerySelector, sample_pairs, select_queries
from gapref.store import PreferenceStore
from gapref.teachers.base import Teacher
from gapref.types import HUMAN_SOURCES, Label


@dataclass(frozen=True)
class RouterConfig:
    """The trust-and-audit policy of the GAN-assisted methods."""

    human_initial: int
    """Labels the person gives before the discriminator may answer (gan-50: 50)."""
    human_budget: int
    """Most labels asked of the person over the run (initial, audits, unsure pairs, fine-tunes)."""
    trust_accuracy: float = 0.7
    """Held-out accuracy on human pairs the discriminator needs before it answers."""
    confidence: float = 0.7
    """The discriminator answers a pair only when q ≥ this or q ≤ 1 − this."""
    unsure_to_human: int = 2
    """Most unsure pairs a round sent to the person instead of being dropped."""
    audits_per_round: int = 4
    """The discriminator's pairs also asked of the person each round."""
    audit_window: int = 10
    """Audits over which agreement is reported (``gan/audit_agreement``)."""
    drift_threshold: float = 3.0
    """The drift test fires when its CUSUM of log-likelihood ratios exceeds this."""
    person_mistake_rate: float = 0.1
    """How often the drift test assumes the person contradicts their own preference."""
    audit_reserve: int = 0
    """Labels of ``human_budget`` kept for audits and fine-tunes after trust."""
    finetune_size: int = 25
    """Fresh human labels asked for a fine-tune (and for each retry before trust)."""


class DriftDetector:
    """A one-sided CUSUM (Page 1954) on audits: has the discriminator stopped knowing better
    than a coin what the person prefers?

    Under "no drift" an audited pair answered with confidence c = max(q, 1 − q) is agreed
    with by a person who slips with rate ε with probability p0 = c(1 − ε) + (1 − c)ε (the
    discriminator is calibrated: its temperature is fitted for it); under "drift", with
    probability 1/2. Each audit adds its log-likelihood ratio log(P_drift / P_no drift) to a
    sum kept at 0 or above; the test fires when the sum exceeds ``threshold``, and starts
    afresh. A disagreement on a confident pair weighs most; an agreement pulls the sum down.

    At the defaults (4 audits a round, threshold 3, ε = 0.1), measured by simulation
    (``tests/test_router.py``): a person who flips preference is caught within 3 rounds ~92%
    of the time, a calibrated discriminator raises 2 or more false alarms in 20 rounds ~4%
    of the time, and a fall to agreement 0.5 is caught within 3 rounds ~40% of the time
    (the information in 12 audits bounds this; more audits a round buy it back).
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

    def __init__(self, config: RouterConfig) -> None:
        self.config = config
        self.trusted = False
        self.human_used = 0
        self.finetunes = 0
        self._audits: deque[bool] = deque(maxlen=config.audit_window)
        self.drift = DriftDetector(config.drift_threshold, config.person_mistake_rate)

    @property
    def human_left(self) -> int:
        return max(0, self.config.human_budget - self.human_used)

    def human_batch_size(self, first: bool) -> int:
        """Size of a human batch to (re)train the discriminator: initial or fine-tune.

        Before trust (the first batch and its retries) the reserve is off limits."""
        wanted = self.config.human_initial if first else self.config.finetune_size
        left = self.human_left
        if not self.trusted and self.finetunes == 0:
            left = max(0, left - self.config.audit_reserve)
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

    def route(self, q: np.ndarray, rng: np.random.Generator) -> Routing:
        """Split pairs with discriminator probabilities ``q`` ``[N]`` among the labelers."""
        c = self.config.confidence
        confident = (q >= c) | (q <= 1 - c)
        machine = np.flatnonzero(confident)
        unsure = np.flatnonzero(~confident)
        # The most uncertain first: those are where a person's answer is worth most.
        unsure = unsure[np.argsort(np.abs(q[unsure] - 0.5), kind="stable")]
        # Audits come first: once the budget runs low, watching the discriminator is worth
        # more than a person's answer to one unsure pair.
        n_audits = min(len(machine), self.config.audits_per_round, self.human_left)
        n_human = min(len(unsure), self.config.unsure_to_human, self.human_left - n_audits)
        # Half where it is least sure (errors start there), half at random (a flip shows
        # fastest where it is confident).
        by_doubt = machine[np.argsort(np.abs(q[machine] - 0.5), kind="stable")]
        unsure_half = by_doubt[: (n_audits + 1) // 2]
        rest = by_doubt[len(unsure_half) :]
        n_random = min(n_audits - len(unsure_half), len(rest))
        audits = np.concatenate([unsure_half, rng.choice(rest, size=n_random, replace=False)])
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


# --- One feedback round ----------------------------------------------------------------------


@dataclass
class FeedbackLoop:
    """Runs a feedback round: select queries, route them, store every answer, refit.

    Collaborators are passed in; the loop owns only the round counter and the labels used.
    ``discriminator`` and ``router`` are None for methods without GAN assistance.
    """

    schedule: Schedule
    cfg: TrainConfig
    buffer: ReplayBuffer
    store: PreferenceStore
    teacher: Teacher
    selector: QuerySelector
    reward_model: RewardModel
    rng: np.random.Generator
    discriminator: Discriminator | None = None
    router: LabelerRouter | None = None
    run_dir: Path | None = None
    labels_used: int = 0
    round_index: int = 0
    flagged: tuple[int, ...] = ()
    refit_pending: bool = False

    def state_dict(self) -> dict[str, object]:
        return {
            "round_index": self.round_index,
            "labels_used": self.labels_used,
            "flagged": list(self.flagged),
            "reward_model": self.reward_model.state_dict(),
            "discriminator": self.discriminator.state_dict() if self.discriminator else None,
            "router": self.router.state_dict() if self.router else None,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.round_index = int(state["round_index"])  # type: ignore[call-overload]
        self.labels_used = int(state["labels_used"])  # type: ignore[call-overload]
        self.flagged = tuple(state["flagged"])  # type: ignore[arg-type]
        self.reward_model.load_state_dict(state["reward_model"])  # type: ignore[arg-type]
        if self.discriminator is not None:
            self.discriminator.load_state_dict(state["discriminator"])  # type: ignore[arg-type]
        if self.router is not None:
            self.router.load_state_dict(state["router"])  # type: ignore[arg-type]

    def catch_up(self) -> dict[str, float | int | bool]:
        """After a crash: answer the queries left pending, and refit if the store got ahead.

        Pending queries are answered as they are (never re-created); labels stored after the
        checkpoint are counted and trained on, so none is asked twice.
        """
        asked: list[tuple[int, Pair]] = []
        for query in self.store.pending():
            pair = (self.store.segment(query.seg1), self.store.segment(query.seg2))
            if query.target == "machine" and self.discriminator is not None:
                p = float(self.discriminator.label_probability([pair])[0])
                self.store.answer(query.id, Label(p=p, source="discriminator"))
            else:
                asked.append((query.id, pair))
        if asked:
            self.teacher.answer([q for q, _ in asked], [pair for _, pair in asked])
        stored = sum(self.store.label_counts().values())
        if stored != self.labels_used:
            self.labels_used = stored
            self.round_index = self.store.num_rounds()
            if self.router is not None:
                self.router.human_used = sum(self.store.label_counts()[s] for s in HUMAN_SOURCES)
            if len(self.buffer) == 0:
                # No experience yet to fit against: fit once learning starts.
                self.refit_pending = True
                return {}
            if self.discriminator is not None:
                self._fit_discriminator()
            if stored:
                return self.fit_reward_model() | self.label_metrics()
        return {}

    def due(self, step: int) -> bool:
        # Labels start after the random warm-up and PEBBLE's pre-training, if any.
        start = self.cfg.learning_starts + self.schedule.pretrain_steps
        if self.refit_pending:
            return step >= start
        next_step = start + self.round_index * self.schedule.every
        return step >= next_step and self.labels_used < self.schedule.budget

    # --- asking --------------------------------------------------------------------------
    def _select(self, n: int) -> list[Pair]:
        scorer = self.reward_model.pair_probabilities if self.reward_model.fitted else None
        return select_queries(
            self.selector,
            self.buffer,
            n,
            self.cfg.segment_length,
            self.rng,
            self.cfg.query_window // self.buffer.n_envs,
            scorer,
            self.cfg.candidates_per_query,
        )

    def _store_queries(self, pairs: list[Pair], target: str) -> list[int]:
        seg_ids = self.store.add_segments([s for pair in pairs for s in pair])
        return self.store.add_queries(
            list(zip(seg_ids[::2], seg_ids[1::2], strict=True)), self.round_index, target=target
        )

    def ask_teacher(self, pairs: list[Pair]) -> list[Label]:
        """The person (or its simulated stand-in) answers; each answer is committed at once."""
        if not pairs:
            return []
        target = "human" if self.teacher.source in HUMAN_SOURCES else "machine"
        labels = self.teacher.answer(self._store_queries(pairs, target), pairs)
        self.labels_used += len(labels)
        if self.router is not None:
            self.router.charge(len(labels))
        return labels

    def ask_discriminator(self, pairs: list[Pair], q: np.ndarray) -> None:
        query_ids = self._store_queries(pairs, "machine")
        for query_id, p in zip(query_ids, q, strict=True):
            self.store.answer(query_id, Label(p=float(p), source="discriminator"))
        self.labels_used += len(pairs)

    # --- the round -----------------------------------------------------------------------
    def run_round(self) -> dict[str, float | int | bool]:
        """One round; returns its metrics (labels by source, fits, GAN-test, audits)."""
        metrics: dict[str, float | int | bool] = {}
        if self.refit_pending:
            # Resumed without a checkpoint: train on the labels already stored, ask nothing.
            self.refit_pending = False
            if self.discriminator is not None:
                self._fit_discriminator()
            return self.fit_reward_model() | {LABELS_TOTAL: self.labels_used}
        fresh: list[Pair] | None = None
        if self.discriminator is None:
            wanted = self.schedule.initial if self.round_index == 0 else self.schedule.per_round
            self.ask_teacher(self._select(min(wanted, self.schedule.budget - self.labels_used)))
        else:
            # The GAN-test's fresh pairs serve the reward model's oracle accuracy too.
            gan_metrics, fresh = self._gan_round()
            metrics |= gan_metrics
        metrics |= self.fit_reward_model(fresh)
        metrics |= {FEEDBACK_ROUND: self.round_index + 1, **self.label_metrics()}
        self.round_index += 1
        return metrics

    def _gan_round(self) -> tuple[dict[str, float | int | bool], list[Pair]]:
        """Who answers this round (module docstring); its metrics and the fresh pairs of its
        GAN-test."""
        disc, router = self.discriminator, self.router
        assert disc is not None and router is not None
        human_before, finetune, coverage = router.human_used, False, float("nan")
        heldout = float("nan")

        # The person trains the discriminator until it is trusted (C1, eq. 1).
        if not router.trusted:
            n = router.human_batch_size(first=not disc.fitted)
            if n > 0:
                self.ask_teacher(self._select(n))
                heldout = self._fit_discriminator()

        # The discriminator answers in the person's place (C2); audits watch it.
        if router.trusted:
            wanted = min(self.schedule.per_round, self.schedule.budget - self.labels_used)
            pairs = self._select(wanted)
            q = disc.label_probability(pairs)
            routing = router.route(q, self.rng)
            coverage = len(routing.machine) / max(len(pairs), 1)
            self.ask_discriminator([pairs[i] for i in routing.machine], q[routing.machine])
            self.ask_teacher([pairs[i] for i in routing.human])
            audits = self.ask_teacher([pairs[i] for i in routing.audits])
            human_p = np.array([np.nan if a.p is None else a.p for a in audits])
            if router.record_audits(human_p, q[routing.audits]):
                # Agreement fell: a fresh human batch fine-tunes the discriminator.
                fresh_batch = router.human_batch_size(first=False)
                self.ask_teacher(self._select(fresh_batch))
                router.finetuned()
                # Fine-tune on the recent answers (the fresh batch and the audits that raised
                # the alarm): if the person changed their mind, older labels say otherwise.
                heldout = self._fit_discriminator(recent=fresh_batch + router.config.audit_window)
                if not router.trusted:
                    # The recent answers alone do not make a trustworthy discriminator (too
                    # few, or the alarm was noise): fit on every human answer instead.
                    heldout = self._fit_discriminator()
                finetune = True

        fresh = self.fresh_pairs()
        return {
            GAN_ORACLE_ACCURACY: disc.oracle_accuracy(fresh) if disc.fitted else float("nan"),
            "gan/heldout_accuracy": heldout,
            GAN_AUDIT_AGREEMENT: router.agreement,
            "gan/drift_statistic": router.drift.statistic,
            "gan/coverage": coverage,
            "gan/trusted": router.trusted,
            GAN_HUMAN_ASKED: router.human_used - human_before,
            GAN_FINETUNE: finetune,
            GAN_FLAGGED: len(self.flagged),
            "gan/temperature": disc.temperature,
        }, fresh

    def _fit_discriminator(self, recent: int | None = None) -> float:
        """Fit on the human labels (the ``recent`` newest only, for a fine-tune); judge trust;
        flag the person's labels it confidently contradicts."""
        disc, router = self.discriminator, self.router
        assert disc is not None and router is not None
        human = self.store.labeled_pairs(HUMAN_SOURCES)
        train = human if recent is None else human.newest(recent)
        if int(np.sum(train.p != 0.5)) < 2:
            return float("nan")
        fit = disc.fit(train, self.rng)
        router.record_fit(fit.heldout_accuracy)
        contradicted = disc.confident_contradictions(human, self.cfg.flag_threshold)
        self.flagged = tuple(query_id for query_id, _, _ in contradicted)
        if self.run_dir is not None:
            sources = dict(zip(human.query_ids.tolist(), human.sources.tolist(), strict=True))
            RunDir(self.run_dir).write_flagged_labels(
                [
                    {"query_id": qid, "label": p, "discriminator": q, "source": sources[qid]}
                    for qid, p, q in contradicted
                ]
            )
        return fit.heldout_accuracy

    def fresh_pairs(self) -> list[Pair]:
        """200 fresh pairs of recent segments, to measure accuracy against the oracle only."""
        return sample_pairs(
            self.buffer,
            200,
            self.cfg.segment_length,
            self.rng,
            self.cfg.query_window // self.buffer.n_envs,
        )

    def label_metrics(self) -> dict[str, float | int]:
        """Labels used, labels by source and the human seconds spent, for the metrics row."""
        counts = self.store.label_counts()
        return {
            LABELS_TOTAL: self.labels_used,
            **{f"feedback/labels_{src}": c for src, c in counts.items()},
            HUMAN_SECONDS: self.store.human_seconds(),
        }

    def unlabeled_pool(self, labeled: int) -> tuple[np.ndarray, np.ndarray] | None:
        """SURF's unlabeled pairs from the recent buffer: ``unlabeled_ratio`` per labeled pair
        (256 to 4096), each segment's observations and actions side by side; None without
        pseudo-labels."""
        if self.schedule.pseudo_threshold is None:
            return None
        n = int(np.clip(self.cfg.unlabeled_ratio * labeled, 256, 4096))
        pairs = sample_pairs(
            self.buffer,
            n,
            self.cfg.segment_length,
            self.rng,
            self.cfg.query_window // self.buffer.n_envs,
        )

        def side(k: int) -> np.ndarray:
            return np.stack([np.concatenate([p[k].obs, p[k].act], -1) for p in pairs])

        return side(0), side(1)

    def fit_reward_model(self, fresh: list[Pair] | None = None) -> dict[str, float]:
        """Eq. 5 on the person's labels plus λ·eq. 6 on the discriminator's, then relabel."""
        data = self.store.labeled_pairs()
        if len(data) == 0:
            return {}
        weights = np.ones(len(data), np.float32)
        machine = data.sources == "discriminator"
        # The literal eq. 6 is two cross-entropies: twice the soft-label one (docs/method.md).
        literal = self.cfg.discriminator_label == "literal"
        weights[machine] = self.cfg.gan_loss_weight * (2.0 if literal else 1.0)
        weights[np.isin(data.query_ids, self.flagged)] = self.cfg.flagged_weight
        fit = self.reward_model.fit(
            data,
            self.rng,
            self.cfg.reward_epochs,
            self.cfg.reward_batch,
            weights=weights,
            unlabeled=self.unlabeled_pool(len(data)),
        )
        oracle_accuracy = self.reward_model.oracle_accuracy(fresh or self.fresh_pairs())
        probe = self.reward_model.reward(
            *self.buffer.sample_obs_act(1024, np.random.default_rng(0))
        )
        if not np.isfinite(probe).all():
            raise NumericalError(
                f"the reward model's output is not finite after the fit on {len(data)} labels "
                f"(round {self.round_index + 1}); the run stopped and its last good checkpoint "
                f"is kept."
            )
        # Relabel the whole replay buffer with the normalised r̂.
        self.reward_model.update_normalisation(*self.buffer.sample_obs_act(50_000, self.rng))
        held = self.reward_model.absorbing_reward() if self.cfg.absorbing_states else None
        self.buffer.relabel(self.reward_model.relabel, absorbing_reward=held)
        return fit.metrics() | {
            ORACLE_ACCURACY: oracle_accuracy,
            ABSORBING_REWARD: self.reward_model.absorbing_reward(),
        }
