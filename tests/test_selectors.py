"""Query selection: each selector picks the pairs its rule says, from the candidates drawn."""

from __future__ import annotations

import numpy as np
import pytest

from gapref.data.replay import ReplayBuffer
from gapref.data.segments import SELECTORS, Pair, select_queries
from gapref.types import Segment


def pair(i: int) -> Pair:
    seg = Segment(
        obs=np.full((4, 2), i, np.float32),
        act=np.zeros((4, 1), np.float32),
        true_reward=np.zeros(4, np.float32),
        sim_state=np.zeros((4, 1)),
    )
    return seg, seg


CANDIDATES = [pair(i) for i in range(6)]
# Per-member P(first preferred) of each candidate: [3 members, 6 pairs].
MEMBERS = np.array(
    [
        [0.50, 0.90, 0.10, 0.55, 0.99, 0.30],
        [0.50, 0.10, 0.10, 0.45, 0.99, 0.70],
        [0.50, 0.50, 0.10, 0.50, 0.99, 0.50],
    ]
)


def scorer(candidates: list[Pair]) -> np.ndarray:
    return MEMBERS[:, [int(c[0].obs[0, 0]) for c in candidates]]


def test_disagreement_picks_the_pairs_the_ensemble_splits_on(rng: np.random.Generator) -> None:
    picked = SELECTORS["disagreement"]().select(CANDIDATES, 2, scorer, rng)
    assert list(picked) == [1, 5]  # std over members: 0.33 and 0.16; the rest agree


def test_entropy_picks_the_pairs_closest_to_a_coin_flip(rng: np.random.Generator) -> None:
    picked = SELECTORS["entropy"]().select(CANDIDATES, 3, scorer, rng)
    # mean P: 0.5, 0.5, 0.1, 0.5, 0.99, 0.5: the four at 0.5 tie; a stable sort keeps order.
    assert list(picked) == [0, 1, 3]
    assert 4 not in SELECTORS["entropy"]().select(CANDIDATES, 5, scorer, rng)


@pytest.mark.parametrize("name", ["uniform", "disagreement", "entropy"])
def test_without_a_fitted_model_every_selector_draws_distinct_pairs_at_random(
    name: str,
) -> None:
    draws = [
        tuple(SELECTORS[name]().select(CANDIDATES, 3, None, np.random.default_rng(seed)))
        for seed in range(20)
    ]
    assert all(len(set(d)) == 3 and set(d) <= set(range(6)) for d in draws)
    assert len(set(draws)) > 5  # not one fixed choice


def test_informed_selectors_look_at_more_candidates_than_they_return(
    rng: np.random.Generator,
) -> None:
    buffer = ReplayBuffer(500, 1, 2, 1, 1)
    for t in range(500):
        obs = rng.normal(size=(1, 2)).astype(np.float32)
        buffer.add(
            obs,
            np.zeros((1, 1)),
            np.zeros(1),
            np.zeros(1, bool),
            obs,
            np.zeros((1, 1)),
            np.array([t]),
        )
    seen: list[int] = []

    def counting(candidates: list[Pair]) -> np.ndarray:
        seen.append(len(candidates))
        return rng.random((3, len(candidates)))

    for name, wanted in (("uniform", 0), ("disagreement", 40), ("entropy", 40)):
        seen.clear()
        pairs = select_queries(SELECTORS[name](), buffer, 10, 5, rng, None, counting, 4)
        assert len(pairs) == 10 and all(a.length == 5 for a, _ in pairs)
        assert seen == ([wanted] if wanted else [])
