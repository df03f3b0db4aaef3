"""Asking, the first half of a feedback round: which pairs to show, whom to ask (the teacher,
or the discriminator once trusted), and storing every question and answer the moment it is
given; the person's doubted labels asked again; a deferring teacher (a person on the page)
waited for. :class:`Asker` owns the count of labels asked."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gapref.data.replay import ReplayBuffer
from gapref.data.segments import (
    Pair,
    PairScorer,
    QuerySelector,
    SegmentScorer,
    policy_vs_best_pairs,
    sample_pairs,
    select_queries,
)
from gapref.data.store import PreferenceStore
from gapref.feedback.config import SAME_EPISODE_SPAN, FeedbackConfig
from gapref.feedback.router import LabelerRouter
from gapref.metrics import REASK_CHANGED, REASKED
from gapref.teachers.base import DeferringTeacher, Teacher
from gapref.types import HUMAN_SOURCES, Label

FRESH_PAIRS = 200
"""Fresh pairs of recent segments a round measures accuracy on, against the oracle only."""


@dataclass
class Asker:
    """Chooses pairs from recent experience and has them answered, storing each answer.

    ``round_index``: the round being asked, set by the loop; ``has_discriminator``: whether
    a discriminator may answer (a person is then never deferred).
    """

    config: FeedbackConfig
    buffer: ReplayBuffer
    store: PreferenceStore
    teacher: Teacher
    selector: QuerySelector
    rng: np.random.Generator
    router: LabelerRouter | None = None
    has_discriminator: bool = False
    labels_used: int = 0
    round_index: int = 0

    @property
    def segment_length(self) -> int:
        """H, as the run resolved it (:func:`gapref.feedback.config.segment_length_of`)."""
        if self.config.segment_length is None:
            raise ValueError("resolve the segment length first (feedback.config.segment_length_of)")
        return self.config.segment_length

    @property
    def deferred(self) -> bool:
        """Whether the teacher's answers may come while training goes on (a person, no
        discriminator, --label-while-training)."""
        return (
            self.config.label_while_training
            and not self.has_discriminator
            and isinstance(self.teacher, DeferringTeacher)
        )

    # --- which pairs ---------------------------------------------------------------------
    def select_pairs(
        self, n: int, scorer: PairScorer | None = None, segment_score: SegmentScorer | None = None
    ) -> list[Pair]:
        """``n`` pairs from recent experience: with --policy-vs-best and ``segment_score``
        (r̂'s segment returns; None before a fit) its share set the newest policy against what
        r̂ ranks best (:func:`policy_vs_best_pairs`), the rest chosen by the run's query
        selector; ``scorer``: the reward model's pair probabilities (selectors that read it),
        None before a fit."""
        share = self.config.policy_vs_best if segment_score is not None else 0.0
        ours = round(share * n)
        pairs = []
        if ours and segment_score is not None:
            pairs = policy_vs_best_pairs(
                self.buffer,
                ours,
                self.segment_length,
                self.rng,
                max(1, self.config.policy_window // self.buffer.n_envs),
                self._window,
                segment_score,
                self.config.candidates_per_query,
            )
        if n - ours <= 0:
            return pairs
        return pairs + select_queries(
            self.selector,
            self.buffer,
            n - ours,
            self.segment_length,
            self.rng,
            self._window,
            scorer,
            self.config.candidates_per_query,
            self._span,
            self.config.same_episode_share,
        )

    def recent_pairs(self, n: int) -> list[Pair]:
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

    def fresh_pairs(self) -> list[Pair]:
        """Fresh pairs of recent segments, to measure accuracy against the oracle only."""
        return self.recent_pairs(FRESH_PAIRS)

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

    def within_budget(self, n: int) -> int:
        """``n`` queries, or the labels the run's budget has left if fewer."""
        return min(n, self.config.label_budget - self.labels_used)

    # --- who answers ---------------------------------------------------------------------
    def _store_queries(self, pairs: list[Pair], target: str) -> list[int]:
        seg_ids = self.store.add_segments([s for pair in pairs for s in pair])
        return self.store.add_queries(
            list(zip(seg_ids[::2], seg_ids[1::2], strict=True)), self.round_index, target=target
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

    def ask_discriminator(self, pairs: list[Pair], q: np.ndarray) -> None:
        """Store the discriminator's answers ``q`` ``[N]`` to ``pairs`` under its name."""
        query_ids = self._store_queries(pairs, "machine")
        for query_id, p in zip(query_ids, q, strict=True):
            self.store.answer(query_id, Label(p=float(p), source="discriminator"))
        self.labels_used += len(pairs)

    def ask_again(self, most: int, flagged: tuple[int, ...] = ()) -> dict[str, int]:
        """Ask the person again about up to ``most`` of their labels the last fits doubted
        (``--reask``): set aside or flipped by the reward fit's selection, or among
        ``flagged`` (contradicted by the discriminator). Each becomes a new query on the same
        stored segments; the first answer stays. Returns the round's counts for its metrics
        row ({} when none asked)."""
        if most <= 0 or self.teacher.source not in HUMAN_SOURCES:
            return {}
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

    # --- a person on the page ------------------------------------------------------------
    def wait_for_person(self) -> None:
        """Block until the person has answered every pending query (a deferring teacher)."""
        behind = [q.id for q in self.store.pending("human")]
        if behind:
            self.teacher.wait(behind, round=self.round_index)  # type: ignore[attr-defined]

    def close(self) -> None:
        """At the end of a run: a deferring teacher finishes what it was asked (its clips)."""
        if isinstance(self.teacher, DeferringTeacher):
            self.teacher.close()
