"""Query selection: each selector picks the pairs its rule says, from the candidates drawn."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gapref.data.replay import ReplayBuffer
from gapref.data.segments import (
    SELECTORS,
    Pair,
    UniformSelector,
    policy_vs_best_pairs,
    select_queries,
)
from gapref.feedback.asking import Asker
from gapref.feedback.config import FeedbackConfig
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


def stepped_buffer(steps: int = 400) -> ReplayBuffer:
    """One env copy, one long episode; obs[0] is the global step."""
    buf = ReplayBuffer(steps, 1, 2, 1, 1)
    for step in range(steps):
        obs = np.array([[step, 0]], np.float32)
        act = np.zeros((1, 1), np.float32)
        buf.add(obs, act, np.ones(1), np.array([False]), obs, np.zeros((1, 1)), [step])
    return buf


def test_policy_vs_best_sets_the_newest_segments_against_what_r_hat_ranks_best(
    rng: np.random.Generator,
) -> None:
    """r̂ here rates a segment by how close it starts to step 100: the best ten of a pool of
    forty are the forty's nearest to 100, each once; the other side of every pair is from the
    newest 50 steps, on either side at random."""
    buf = stepped_buffer()

    def score(segments: list[Segment]) -> np.ndarray:
        return -np.abs(np.array([s.obs[0, 0] for s in segments]) - 100.0)

    pairs = policy_vs_best_pairs(buf, 10, 5, rng, recent=50, window=None, score=score, pool=4)
    assert len(pairs) == 10
    newest, best, firsts = [], [], 0
    for a, b in pairs:
        mine_first = a.obs[0, 0] >= 400 - 50
        firsts += mine_first
        mine, other = (a, b) if mine_first else (b, a)
        assert mine.obs[0, 0] >= 400 - 50  # the newest policy's
        newest.append(mine.obs[0, 0])
        best.append(other.obs[0, 0])
    assert 0 < firsts < 10  # sides drawn at random
    # The best quarter of a random pool: far nearer than random segments (~123 on average;
    # the pool's best quarter ~ 45):
    assert np.mean(np.abs(np.array(best) - 100.0)) < 70
    # r̂'s order: the pairs come best first.
    distances = np.abs(np.array(best) - 100.0)
    assert np.all(np.diff(distances) >= 0)


def test_a_share_of_the_rounds_queries_are_policy_vs_best_once_r_hat_is_fitted() -> None:
    """--policy-vs-best 0.6 of 10 queries: 6 set the newest 50 steps against r̂'s best (r̂
    here prefers the oldest steps), 4 drawn by the selector from the whole window; before a
    fit (no segment score) all 10 are the selector's."""
    buf = stepped_buffer()
    config = FeedbackConfig(
        policy_vs_best=0.6, policy_window=50, segment_length=5, query_window=400
    )
    asker = Asker(
        config, buf, store=None, teacher=None, selector=UniformSelector(),  # type: ignore[arg-type]
        rng=np.random.default_rng(1),
    )  # fmt: skip

    def oldest(segments: list[Segment]) -> np.ndarray:
        return -np.array([s.obs[0, 0] for s in segments])

    def newest_in(pair: Pair) -> bool:
        return max(pair[0].obs[0, 0], pair[1].obs[0, 0]) >= 350

    def oldest_in(pair: Pair) -> float:
        return min(pair[0].obs[0, 0], pair[1].obs[0, 0])

    pairs = asker.select_pairs(10, None, oldest)
    assert len(pairs) == 10
    assert all(newest_in(p) and oldest_in(p) < 100 for p in pairs[:6])
    assert sum(newest_in(p) for p in pairs[6:]) < 4  # the selector's: from anywhere
    before = asker.select_pairs(10)
    assert sum(newest_in(p) and oldest_in(p) < 100 for p in before) < 4


def test_once_fitted_the_loop_asks_the_newest_policy_against_r_hats_best(
    tmp_path: Path,
) -> None:
    """The feedback loop hands r̂'s segment scores to the asker after the first fit: of the
    second round's 6 queries, 3 (--policy-vs-best 0.5) hold a segment of the newest 300 steps
    and one that r̂ rates above three quarters of the buffer's segments."""
    from gapref.config import train_config
    from gapref.data.store import PreferenceStore
    from gapref.feedback import FeedbackLoop
    from gapref.preference.reward_model import RewardModel
    from gapref.teachers import OracleTeacher, ScriptedTeacher
    from test_router import toy_buffer

    rng = np.random.default_rng(0)
    cfg = train_config(
        method="synthetic-175", labels_initial=20, labels_per_round=6, feedback_every=1,
        segment_length=10, query_window=3000, learning_starts=0, reward_ensemble=2,
        reward_hidden=(32, 32), reward_epochs=5, policy_vs_best=0.5, policy_window=300,
        out=tmp_path,
    )  # fmt: skip
    buffer = toy_buffer(rng)
    with PreferenceStore(tmp_path / "prefs.sqlite") as store:
        loop = FeedbackLoop(
            config=cfg.feedback, learning_starts=0, buffer=buffer, store=store,
            teacher=ScriptedTeacher(OracleTeacher(), store, rng), selector=UniformSelector(),
            reward_model=RewardModel(3, 1, config=cfg.reward), rng=rng, run_dir=tmp_path,
        )  # fmt: skip
        assert len(loop.select_pairs(6)) == 6  # before a fit: the selector's alone
        loop.run_round()
        pairs = loop.select_pairs(6)
        model = loop.reward_model
        typical = np.quantile(model.segment_scores(buffer.sample_segments(200, 10, rng)), 0.75)
        for a, b in pairs[:3]:
            mine, other = (a, b) if a.start_step >= 2700 else (b, a)
            assert mine.start_step >= 2700
            assert model.segment_scores([other])[0] > typical
