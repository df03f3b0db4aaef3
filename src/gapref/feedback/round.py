"""One feedback round, as the paper's Algorithm 1 runs it: select queries, ask the teacher
(or, once trusted, the discriminator: :mod:`gapref.feedback.gan`), store every answer as it
is given (:mod:`gapref.feedback.asking`), then fit the reward model on all of them and
relabel the replay buffer (:mod:`gapref.feedback.learning`). The whole round reads top to
bottom in :meth:`FeedbackLoop.run_round`; the loop owns the round counter, its checkpoint
and the catch-up after a crash."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gapref.data.segments import Pair, QuerySelector
from gapref.data.store import PreferenceStore
from gapref.feedback.asking import Asker
from gapref.feedback.config import FeedbackConfig
from gapref.feedback.gan import GanAssistant
from gapref.feedback.learning import AnswerLearner
from gapref.feedback.router import LabelerRouter
from gapref.metrics import FEEDBACK_ROUND, HUMAN_SECONDS, LABELS_TOTAL, REASKED, labels_key
from gapref.preference.discriminator import Discriminator
from gapref.preference.reward_model import RewardModel
from gapref.rl.replay import LearnerReplayBuffer
from gapref.teachers.base import Teacher
from gapref.types import HUMAN_SOURCES, Label


class FeedbackLoop:
    """Runs a feedback round: select queries, route them, store every answer, refit.

    Collaborators are passed in. ``discriminator`` and ``router`` are None for methods
    without GAN assistance; with them, the loop asks its
    :class:`~gapref.feedback.gan.GanAssistant` (``gan``) what that side decides. The round's
    two halves have an owner each: ``asker`` (:class:`~gapref.feedback.asking.Asker`: the
    pairs, the answers, the labels used) and ``learner``
    (:class:`~gapref.feedback.learning.AnswerLearner`: the fits and the relabel).
    """

    def __init__(
        self,
        config: FeedbackConfig,
        learning_starts: int,
        buffer: LearnerReplayBuffer,
        store: PreferenceStore,
        teacher: Teacher,
        selector: QuerySelector,
        reward_model: RewardModel,
        rng: np.random.Generator,
        discriminator: Discriminator | None = None,
        router: LabelerRouter | None = None,
        run_dir: Path | None = None,
    ) -> None:
        self.config, self.learning_starts = config, learning_starts
        self.buffer, self.store, self.teacher, self.rng = buffer, store, teacher, rng
        self.reward_model, self.discriminator, self.router = reward_model, discriminator, router
        self.refit_pending = False
        self.gan: GanAssistant | None = None
        if discriminator is not None:
            assert router is not None, "a discriminator answers through its router"
            self.gan = GanAssistant(discriminator, router, config.flag_threshold, rng)
        self.asker = Asker(
            config, buffer, store, teacher, selector, rng, router, discriminator is not None
        )
        self.learner = AnswerLearner(
            config,
            buffer,
            store,
            reward_model,
            rng,
            self.asker.recent_pairs,
            discriminator,
            self.gan,
            run_dir,
        )

    # The round counter and the labels used: the asker's, which stores them with each query.
    @property
    def round_index(self) -> int:
        return self.asker.round_index

    @round_index.setter
    def round_index(self, value: int) -> None:
        self.asker.round_index = value

    @property
    def labels_used(self) -> int:
        return self.asker.labels_used

    @labels_used.setter
    def labels_used(self, value: int) -> None:
        self.asker.labels_used = value

    @property
    def segment_length(self) -> int:
        return self.asker.segment_length

    @property
    def deferred(self) -> bool:
        return self.asker.deferred

    def close(self) -> None:
        self.asker.close()

    def state_dict(self) -> dict[str, object]:
        return {
            "round_index": self.round_index,
            "labels_used": self.labels_used,
            "flagged": list(self.gan.flagged) if self.gan else [],
            "reward_model": self.reward_model.state_dict(),
            "discriminator": self.discriminator.state_dict() if self.discriminator else None,
            "router": self.router.state_dict() if self.router else None,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.round_index = int(state["round_index"])  # type: ignore[call-overload]
        self.labels_used = int(state["labels_used"])  # type: ignore[call-overload]
        if self.gan is not None:
            self.gan.flagged = tuple(state["flagged"])  # type: ignore[arg-type]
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
            self.learner.fit_discriminator()
            if stored:
                return self.learner.fit_reward_model(self.round_index) | self.label_metrics()
        return {}

    def due(self, step: int) -> bool:
        start = self.config.first_round_step(self.learning_starts)
        if self.refit_pending:
            return step >= start
        next_step = start + self.round_index * self.config.feedback_every
        return step >= next_step and self.labels_used < self.config.label_budget

    def label_metrics(self) -> dict[str, float | int]:
        """Labels used, labels by source and the human seconds spent, for the metrics row."""
        counts = self.store.label_counts()
        return {
            LABELS_TOTAL: self.labels_used,
            **{labels_key(src): c for src, c in counts.items()},
            HUMAN_SECONDS: self.store.human_seconds(),
        }

    def select_pairs(self, n: int) -> list[Pair]:
        """``n`` pairs chosen by the run's query selector, scored by r̂ once it is fitted."""
        model = self.reward_model
        if not model.fitted:
            return self.asker.select_pairs(n)
        return self.asker.select_pairs(n, model.pair_probabilities, model.segment_scores)

    # --- the round -----------------------------------------------------------------------
    def run_round(self) -> dict[str, float | int | bool]:
        """One round; returns its metrics (labels by source, fits, GAN-test, audits)."""
        ask, learn = self.asker, self.learner
        if self.refit_pending:
            # Resumed without a checkpoint: train on the labels already stored, ask nothing.
            self.refit_pending = False
            learn.fit_discriminator()
            return learn.fit_reward_model(self.round_index) | {LABELS_TOTAL: self.labels_used}
        if ask.deferred:
            ask.wait_for_person()  # behind by a whole round: the person catches up first
        first = self.round_index == 0
        # The person's doubted labels, asked again before anything new (--reask).
        flagged = self.gan.flagged if self.gan is not None else ()
        metrics: dict[str, float | int | bool] = dict(
            ask.ask_again(0 if first else ask.within_budget(self.config.reask), flagged)
        )
        fresh: list[Pair] | None = None
        if self.gan is None:
            wanted = self.config.labels_initial if first else self.config.labels_per_round
            wanted = max(0, wanted - int(metrics.get(REASKED, 0)))  # re-asks are among them
            ask.ask_teacher(self.select_pairs(ask.within_budget(wanted)))
            if ask.deferred and first:
                ask.wait_for_person()  # before the first answers there is nothing to fit
        else:
            gan = self.gan
            gan.start_round()
            # The person trains the discriminator until it is trusted (C1, eq. 1).
            n = gan.person_batch(self.round_index)
            if n > 0:
                batch = self.select_pairs(n)
                gan.heard_person(batch, ask.ask_teacher(batch))
                learn.fit_discriminator()
            # The discriminator answers in the person's place (C2); audits watch it.
            if gan.trusted:
                pairs = self.select_pairs(ask.within_budget(self.config.labels_per_round))
                routed = gan.route(pairs, learn.reward_order(pairs))
                ask.ask_discriminator(routed.machine, routed.q)
                ask.ask_teacher(routed.human)
                finetune = gan.audited(routed, ask.ask_teacher(routed.audits))
                if finetune is not None:
                    # Agreement fell: a fresh human batch fine-tunes the discriminator.
                    batch = self.select_pairs(finetune)
                    gan.heard_person(batch, ask.ask_teacher(batch))
                    gan.finetuned()
                    # Fine-tune on the recent answers (the fresh batch and the audits that
                    # raised the alarm): if the person changed their mind, older labels say
                    # otherwise.
                    learn.fit_discriminator(recent=finetune + gan.router.config.audit_window)
                    if not gan.trusted:
                        # The recent answers alone do not make a trustworthy discriminator
                        # (too few, or the alarm was noise): fit on every human answer.
                        learn.fit_discriminator()
            # The GAN-test's fresh pairs serve the reward model's oracle accuracy too.
            fresh = ask.fresh_pairs()
            metrics |= gan.metrics(fresh)
        metrics |= learn.fit_reward_model(self.round_index, fresh)
        metrics |= {FEEDBACK_ROUND: self.round_index + 1, **self.label_metrics()}
        self.round_index += 1
        return metrics
