"""One feedback round, as the paper's Algorithm 1 runs it: select queries, ask the teacher
(or, once trusted, the discriminator: :mod:`gapref.feedback.gan`), store every answer as it
is given, refit the reward model on all of them and relabel the replay buffer. The whole
round reads top to bottom in :meth:`FeedbackLoop.run_round`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gapref.data.replay import ReplayBuffer
from gapref.data.segments import Pair, QuerySelector, sample_pairs, select_queries
from gapref.data.store import PreferenceStore
from gapref.feedback.config import SAME_EPISODE_SPAN, FeedbackConfig
from gapref.feedback.gan import GanAssistant
from gapref.feedback.router import LabelerRouter
from gapref.learn.denoise import Selection, score_selection
from gapref.learn.discriminator import Discriminator
from gapref.learn.reward_model import RewardModel
from gapref.metrics import (
    ABSORBING_REWARD,
    DENOISE_CAUGHT,
    DENOISE_PERSON_WRONG,
    DENOISE_PRECISION,
    DENOISE_RECALL,
    DENOISE_THROWN,
    EXPLORATION_BONUS,
    FEEDBACK_ROUND,
    HUMAN_SECONDS,
    LABELS_TOTAL,
    ORACLE_ACCURACY,
    REASK_CHANGED,
    REASKED,
    NumericalError,
    labels_key,
)
from gapref.rundir import RunDir
from gapref.teachers.base import DeferringTeacher, Teacher
from gapref.types import HUMAN_SOURCES, Label, LabeledPairs

PROBE_SEED = 0
"""Seed of the transitions a fit's output is checked on for NaNs: a draw of its own, so that
the check never moves the run's random stream (the pinned runs draw nothing extra)."""


@dataclass
class FeedbackLoop:
    """Runs a feedback round: select queries, route them, store every answer, refit.

    Collaborators are passed in; the loop owns only the round counter and the labels used.
    ``discriminator`` and ``router`` are None for methods without GAN assistance; with them,
    the loop asks its :class:`~gapref.feedback.gan.GanAssistant` (``gan``) what that side
    decides.
    """

    config: FeedbackConfig
    learning_starts: int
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
    refit_pending: bool = False
    gan: GanAssistant | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if self.discriminator is not None:
            assert self.router is not None, "a discriminator answers through its router"
            self.gan = GanAssistant(
                self.discriminator, self.router, self.config.flag_threshold, self.rng
            )

    @property
    def segment_length(self) -> int:
        """H, as the run resolved it (:func:`gapref.feedback.config.segment_length_of`)."""
        if self.config.segment_length is None:
            raise ValueError("resolve the segment length first (feedback.config.segment_length_of)")
        return self.config.segment_length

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
            self._fit_discriminator()
            if stored:
                return self.fit_reward_model() | self.label_metrics()
        return {}

    def due(self, step: int) -> bool:
        start = self.config.first_round_step(self.learning_starts)
        if self.refit_pending:
            return step >= start
        next_step = start + self.round_index * self.config.feedback_every
        return step >= next_step and self.labels_used < self.config.label_budget

    # --- asking --------------------------------------------------------------------------
    def select_pairs(self, n: int) -> list[Pair]:
        """``n`` pairs chosen by the run's query selector from recent experience."""
        scorer = self.reward_model.pair_probabilities if self.reward_model.fitted else None
        return select_queries(
            self.selector,
            self.buffer,
            n,
            self.segment_length,
            self.rng,
            self._window,
            scorer,
            self.config.candidates_per_query,
            self._span,
            self.config.same_episode_share,
        )

    @property
    def _span(self) -> int | None:
        """Steps of one episode both segments of a pair come from (None: any two episodes)."""
        if not self.config.same_episode_pairs:
            return None
        return SAME_EPISODE_SPAN * self.segment_length

    @property
    def _window(self) -> int:
        """The query window in vector steps: the recent experience pairs come from."""
        return self.config.query_window // self.buffer.n_envs

    def _recent_pairs(self, n: int) -> list[Pair]:
        """``n`` pairs drawn uniformly from the query window (none chosen by the selector)."""
        return sample_pairs(
            self.buffer,
            n,
            self.segment_length,
            self.rng,
            self._window,
            self._span,
            self.config.same_episode_share,
        )

    def _within_budget(self, n: int) -> int:
        """``n`` queries, or the labels the run's budget has left if fewer."""
        return min(n, self.config.label_budget - self.labels_used)

    def _store_queries(self, pairs: list[Pair], target: str) -> list[int]:
        seg_ids = self.store.add_segments([s for pair in pairs for s in pair])
        return self.store.add_queries(
            list(zip(seg_ids[::2], seg_ids[1::2], strict=True)), self.round_index, target=target
        )

    @property
    def deferred(self) -> bool:
        """Whether the teacher's answers may come while training goes on (a person, no
        discriminator, --label-while-training)."""
        return (
            self.config.label_while_training
            and self.discriminator is None
            and isinstance(self.teacher, DeferringTeacher)
        )

    def ask_teacher(self, pairs: list[Pair]) -> list[Label]:
        """The person (or its simulated stand-in) answers; each answer is committed at once.
        A deferring teacher (:attr:`deferred`) is only asked: its answers come later."""
        if not pairs:
            return []
        target = "human" if self.teacher.source in HUMAN_SOURCES else "machine"
        return self._ask(self._store_queries(pairs, target), pairs)

    def _ask(self, query_ids: list[int], pairs: list[Pair]) -> list[Label]:
        """The teacher answers stored queries (see :meth:`ask_teacher`)."""
        if self.deferred:
            self.teacher.ask(query_ids, pairs)  # type: ignore[attr-defined]
            self.labels_used += len(pairs)
            return []
        labels = self.teacher.answer(query_ids, pairs)
        self.labels_used += len(labels)
        if self.router is not None:
            self.router.charge(len(labels))
        return labels

    def ask_again(self, most: int) -> dict[str, int]:
        """Ask the person again about up to ``most`` of their labels the last fits doubted
        (``--reask``): set aside or flipped by the reward fit's selection, or contradicted
        by the discriminator. Each becomes a new query on the same stored segments; the first
        answer stays. Returns the round's counts for its metrics row ({} when none asked)."""
        if most <= 0 or self.teacher.source not in HUMAN_SOURCES:
            return {}
        flagged = self.gan.flagged if self.gan is not None else ()
        doubted = sorted(set(self.store.verdicts.doubted(HUMAN_SOURCES)) | set(flagged))
        chosen = []
        for query_id in doubted:
            query = self.store.query(query_id)
            if self.store.times_asked(query.seg1, query.seg2) == 1:
                chosen.append(query)
            if len(chosen) == most:
                break
        if not chosen:
            return {}
        first = self.store.active_labels([q.id for q in chosen])
        query_ids = self.store.add_queries(
            [(q.seg1, q.seg2) for q in chosen], self.round_index, target="human"
        )
        pairs = [(self.store.segment(q.seg1), self.store.segment(q.seg2)) for q in chosen]
        again = self._ask(query_ids, pairs)
        changed = sum(
            label.p != first[q.id].p
            for q, label in zip(chosen, again, strict=False)
            if q.id in first
        )
        return {REASKED: len(chosen)} | ({REASK_CHANGED: changed} if again else {})

    def close(self) -> None:
        """At the end of a run: a deferring teacher finishes what it was asked (its clips)."""
        if isinstance(self.teacher, DeferringTeacher):
            self.teacher.close()

    def wait_for_person(self) -> None:
        """Block until the person has answered every pending query (a deferring teacher)."""
        behind = [q.id for q in self.store.pending("human")]
        if behind:
            self.teacher.wait(behind, round=self.round_index)  # type: ignore[attr-defined]

    def ask_discriminator(self, pairs: list[Pair], q: np.ndarray) -> None:
        query_ids = self._store_queries(pairs, "machine")
        for query_id, p in zip(query_ids, q, strict=True):
            self.store.answer(query_id, Label(p=float(p), source="discriminator"))
        self.labels_used += len(pairs)

    # --- the round -----------------------------------------------------------------------
    def run_round(self) -> dict[str, float | int | bool]:
        """One round; returns its metrics (labels by source, fits, GAN-test, audits)."""
        if self.refit_pending:
            # Resumed without a checkpoint: train on the labels already stored, ask nothing.
            self.refit_pending = False
            self._fit_discriminator()
            return self.fit_reward_model() | {LABELS_TOTAL: self.labels_used}
        if self.deferred:
            self.wait_for_person()  # behind by a whole round: the person catches up first
        first = self.round_index == 0
        # The person's doubted labels, asked again before anything new (--reask).
        metrics: dict[str, float | int | bool] = dict(
            self.ask_again(0 if first else self._within_budget(self.config.reask))
        )
        fresh: list[Pair] | None = None
        if self.gan is None:
            wanted = self.config.labels_initial if first else self.config.labels_per_round
            wanted = max(0, wanted - int(metrics.get(REASKED, 0)))  # re-asks are among them
            self.ask_teacher(self.select_pairs(self._within_budget(wanted)))
            if self.deferred and first:
                self.wait_for_person()  # before the first answers there is nothing to fit
        else:
            gan = self.gan
            gan.start_round()
            # The person trains the discriminator until it is trusted (C1, eq. 1).
            n = gan.person_batch(self.round_index)
            if n > 0:
                batch = self.select_pairs(n)
                gan.heard_person(batch, self.ask_teacher(batch))
                self._fit_discriminator()
            # The discriminator answers in the person's place (C2); audits watch it.
            if gan.trusted:
                pairs = self.select_pairs(self._within_budget(self.config.labels_per_round))
                routed = gan.route(pairs, self._reward_order(pairs))
                self.ask_discriminator(routed.machine, routed.q)
                self.ask_teacher(routed.human)
                finetune = gan.audited(routed, self.ask_teacher(routed.audits))
                if finetune is not None:
                    # Agreement fell: a fresh human batch fine-tunes the discriminator.
                    batch = self.select_pairs(finetune)
                    gan.heard_person(batch, self.ask_teacher(batch))
                    gan.finetuned()
                    # Fine-tune on the recent answers (the fresh batch and the audits that
                    # raised the alarm): if the person changed their mind, older labels say
                    # otherwise.
                    self._fit_discriminator(recent=finetune + gan.router.config.audit_window)
                    if not gan.trusted:
                        # The recent answers alone do not make a trustworthy discriminator
                        # (too few, or the alarm was noise): fit on every human answer.
                        self._fit_discriminator()
            # The GAN-test's fresh pairs serve the reward model's oracle accuracy too.
            fresh = self.fresh_pairs()
            metrics |= gan.metrics(fresh)
        metrics |= self.fit_reward_model(fresh)
        metrics |= {FEEDBACK_ROUND: self.round_index + 1, **self.label_metrics()}
        self.round_index += 1
        return metrics

    def _reward_order(self, pairs: list[Pair]) -> np.ndarray | None:
        """Where the reward model as it stands prefers each pair's first segment ``[N]``
        (bool); None before its first fit."""
        if not self.reward_model.fitted:
            return None
        return self.reward_model.pair_probabilities(pairs).mean(0) > 0.5

    def _fit_discriminator(self, recent: int | None = None) -> None:
        """Fit the discriminator (if any) on the person's labels; keep what it flags."""
        if self.gan is None:
            return
        flagged = self.gan.fit(self.store.labeled_pairs(HUMAN_SOURCES), recent)
        if flagged is not None and self.run_dir is not None:
            RunDir(self.run_dir).write_flagged_labels(flagged)

    def fresh_pairs(self) -> list[Pair]:
        """200 fresh pairs of recent segments, to measure accuracy against the oracle only."""
        return self._recent_pairs(200)

    def label_metrics(self) -> dict[str, float | int]:
        """Labels used, labels by source and the human seconds spent, for the metrics row."""
        counts = self.store.label_counts()
        return {
            LABELS_TOTAL: self.labels_used,
            **{labels_key(src): c for src, c in counts.items()},
            HUMAN_SECONDS: self.store.human_seconds(),
        }

    def unlabeled_pool(self, labeled: int) -> tuple[np.ndarray, np.ndarray] | None:
        """SURF's unlabeled pairs from the recent buffer: ``unlabeled_ratio`` per labeled pair
        (256 to 4096), each segment's observations and actions side by side; None without
        pseudo-labels."""
        if self.reward_model.config.pseudo_threshold is None:
            return None
        n = int(np.clip(self.reward_model.config.unlabeled_ratio * labeled, 256, 4096))
        pairs = self._recent_pairs(n)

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
        literal = self.discriminator is not None and self.discriminator.label_form == "literal"
        weights[machine] = self.config.gan_loss_weight * (2.0 if literal else 1.0)
        flagged = self.gan.flagged if self.gan is not None else ()
        weights[np.isin(data.query_ids, flagged)] = self.config.flagged_weight
        fit = self.reward_model.fit(
            data, self.rng, weights=weights, unlabeled=self.unlabeled_pool(len(data))
        )
        if fit.selection is not None:  # what the fit did with each label, beside the label
            verdicts = np.full(len(data), "trained", dtype=object)
            verdicts[fit.selection.dropped] = "set aside"
            verdicts[fit.selection.flipped] = "flipped"
            self.store.verdicts.record(data.query_ids.tolist(), verdicts.tolist(), self.round_index)
        denoised = self._denoise_score(data, fit.selection)
        oracle_accuracy = self.reward_model.oracle_accuracy(fresh or self.fresh_pairs())
        probe = self.reward_model.reward(
            *self.buffer.sample_obs_act(1024, np.random.default_rng(PROBE_SEED))
        )
        if not np.isfinite(probe).all():
            raise NumericalError(
                f"the reward model's output is not finite after the fit on {len(data)} labels "
                f"(round {self.round_index + 1}); the run stopped and its last good checkpoint "
                f"is kept."
            )
        # Relabel the whole replay buffer with the normalised r̂.
        self.reward_model.update_normalisation(*self.buffer.sample_obs_act(50_000, self.rng))
        held = self.reward_model.absorbing_reward() if self.config.absorbing_states else None
        beta = self.reward_model.config.bonus_at(self.buffer.env_steps)
        self.buffer.relabel(
            lambda obs, act: self.reward_model.relabel(obs, act, beta), absorbing_reward=held
        )
        explore = {EXPLORATION_BONUS: beta} if self.reward_model.config.uses_spread else {}
        return (
            fit.metrics()
            | denoised
            | explore
            | {
                ORACLE_ACCURACY: oracle_accuracy,
                ABSORBING_REWARD: self.reward_model.absorbing_reward(),
            }
        )

    def _denoise_score(self, data: LabeledPairs, selection: Selection | None) -> dict[str, float]:
        """Against the true return, a simulated person's labels (evaluation only): how many
        are wrong and, where the fit's selection (RIME) or the discriminator's flags judged
        them, how many of the wrong ones they caught, how many right ones they set aside, and
        so their precision and recall. {} without such labels."""
        person = data.sources == "simulated_human"
        if not person.any():
            return {}
        aside = np.zeros(len(data), bool)
        if selection is not None:
            aside[selection.dropped] = aside[selection.flipped] = True
        if self.gan is not None:
            aside |= np.isin(data.query_ids, self.gan.flagged)
        diff = self.store.true_return_differences(data.query_ids.tolist())
        score = score_selection(np.asarray(data.p), diff, aside, person)
        if selection is None and self.gan is None:
            return {DENOISE_PERSON_WRONG: float(score.wrong)}  # nothing judged the labels
        return {
            DENOISE_PERSON_WRONG: float(score.wrong),
            DENOISE_CAUGHT: float(score.caught),
            DENOISE_THROWN: float(score.thrown),
            DENOISE_PRECISION: score.precision,
            DENOISE_RECALL: score.recall,
        }
