"""Candidate segment pairs and query selection.

A selector is a small class behind :class:`QuerySelector`, picked by name from
:data:`SELECTORS`: ``uniform`` (random pairs), ``disagreement`` (Christiano et al. 2017: the
variance of P̂(τ1 ≻ τ2) across the reward ensemble) and ``entropy`` (B-Pref: the entropy of the
ensemble-mean P̂, i.e. pairs closest to a coin flip). :func:`policy_vs_best_pairs` builds pairs
of another kind: the newest policy's segment against one the reward model ranks best.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from gapref.data.replay import ReplayBuffer
from gapref.types import Pair, Segment

PairScorer = Callable[[list[Pair]], np.ndarray]
"""Per-member probabilities ``[n_members, N]`` that the first segment of each pair is preferred."""

SegmentScorer = Callable[[list[Segment]], np.ndarray]
"""The reward model's predicted return ``[N]`` of each segment (its ensemble's mean)."""


class QuerySelector(Protocol):
    """Picks ``n`` of the candidate pairs to ask about; returns their indices."""

    #: How many candidates this selector wants per query it returns.
    oversample: bool

    def select(
        self, candidates: list[Pair], n: int, scorer: PairScorer | None, rng: np.random.Generator
    ) -> np.ndarray: ...


class UniformSelector:
    oversample = False

    def select(
        self, candidates: list[Pair], n: int, scorer: PairScorer | None, rng: np.random.Generator
    ) -> np.ndarray:
        return rng.permutation(len(candidates))[:n]


class DisagreementSelector:
    oversample = True

    def select(
        self, candidates: list[Pair], n: int, scorer: PairScorer | None, rng: np.random.Generator
    ) -> np.ndarray:
        if scorer is None:
            return UniformSelector().select(candidates, n, None, rng)
        return np.argsort(-scorer(candidates).std(0), kind="stable")[:n]


class EntropySelector:
    oversample = True

    def select(
        self, candidates: list[Pair], n: int, scorer: PairScorer | None, rng: np.random.Generator
    ) -> np.ndarray:
        if scorer is None:
            return UniformSelector().select(candidates, n, None, rng)
        p = np.clip(scorer(candidates).mean(0), 1e-6, 1 - 1e-6)
        entropy = -(p * np.log(p) + (1 - p) * np.log(1 - p))
        return np.argsort(-entropy, kind="stable")[:n]


SELECTORS: dict[str, type[QuerySelector]] = {
    "uniform": UniformSelector,
    "disagreement": DisagreementSelector,
    "entropy": EntropySelector,
}


def sample_pairs(
    buffer: ReplayBuffer,
    n: int,
    length: int,
    rng: np.random.Generator,
    window: int | None,
    span: int | None = None,
    share: float = 1.0,
) -> list[Pair]:
    """``n`` random pairs of segments from the recent experience in ``buffer``; with
    ``span``, ``share`` of them (rounded) have both segments start at two different random
    steps of one ``span``-step stretch of one episode: they share its goal, and neither is
    always the earlier (a stretch that fell is padded as :meth:`ReplayBuffer.sample_segments`
    pads); the rest, and all without ``span``, pair segments of any two episodes. Same-episode
    pairs come first."""
    same = 0 if span is None else round(share * n)
    across: list[Pair] = []
    if n > same:
        segments = buffer.sample_segments(2 * (n - same), length, rng, window)
        across = list(zip(segments[: n - same], segments[n - same :], strict=True))
    if span is None or same == 0:
        return across
    if span <= length:
        raise ValueError(f"a same-episode span of {span} steps holds no two {length}-step segments")
    pairs = []
    for whole in buffer.sample_segments(same, span, rng, window):
        first, second = rng.choice(span - length + 1, size=2, replace=False)
        pairs.append(
            (
                _stretch(whole, int(first), length, buffer.n_envs),
                _stretch(whole, int(second), length, buffer.n_envs),
            )
        )
    return pairs + across


def _stretch(segment: Segment, start: int, length: int, n_envs: int) -> Segment:
    """Steps ``start`` to ``start + length`` of ``segment`` (a vector env of ``n_envs`` copies
    numbers its steps over all copies)."""
    cut = slice(start, start + length)
    return Segment(
        obs=np.ascontiguousarray(segment.obs[cut]),
        act=np.ascontiguousarray(segment.act[cut]),
        true_reward=segment.true_reward[cut],
        sim_state=segment.sim_state[cut],
        start_step=segment.start_step + start * n_envs,
        env_index=segment.env_index,
    )


def select_queries(
    selector: QuerySelector,
    buffer: ReplayBuffer,
    n: int,
    length: int,
    rng: np.random.Generator,
    window: int | None,
    scorer: PairScorer | None,
    candidates_per_query: int,
    span: int | None = None,
    share: float = 1.0,
) -> list[Pair]:
    """Draw candidates (``candidates_per_query`` x ``n`` for informed selectors) and pick ``n``;
    ``span`` and ``share`` as :func:`sample_pairs` takes them."""
    n_candidates = n * candidates_per_query if selector.oversample and scorer else n
    candidates = sample_pairs(buffer, n_candidates, length, rng, window, span, share)
    return [candidates[i] for i in selector.select(candidates, n, scorer, rng)]


def policy_vs_best_pairs(
    buffer: ReplayBuffer,
    n: int,
    length: int,
    rng: np.random.Generator,
    recent: int,
    window: int | None,
    score: SegmentScorer,
    pool: int,
) -> list[Pair]:
    """``n`` pairs, each a segment of the newest policy (the last ``recent`` vector steps)
    against one of the ``pool`` x ``n`` segments drawn from the last ``window`` vector steps
    that ``score`` ranks highest (the best ``n`` of them, each used once; the policy's segment
    is first or second at random). Asked of the person, they check r̂ where the actor is
    heading: what r̂ rates best, against what the policy does now."""
    if n <= 0:
        return []
    mine = buffer.sample_segments(n, length, rng, recent)
    others = buffer.sample_segments(max(pool, 1) * n, length, rng, window)
    best = np.argsort(-np.asarray(score(others)), kind="stable")[:n]
    swap = rng.random(n) < 0.5
    return [
        (others[j], mine[i]) if swap[i] else (mine[i], others[j])
        for i, j in enumerate(best.tolist())
    ]
