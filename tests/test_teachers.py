"""The oracle's B-Pref knobs produce the rates they promise; every registered teacher answers
stored queries and commits its answers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gapref.data.store import PreferenceStore
from gapref.teachers import (
    TEACHERS,
    OracleTeacher,
    SimulatedHuman,
    TeacherContext,
    TeacherKnobs,
    WebTeacher,
    make_script,
    make_teacher,
)
from gapref.types import Segment


def segment(rewards: np.ndarray) -> Segment:
    h = len(rewards)
    return Segment(
        obs=np.zeros((h, 2), np.float32),
        act=np.zeros((h, 1), np.float32),
        true_reward=np.asarray(rewards, np.float32),
        sim_state=np.zeros((h, 2)),
    )


def random_pairs(
    n: int, rng: np.random.Generator, h: int = 10, mean: float = 1.0
) -> list[tuple[Segment, Segment]]:
    return [(segment(rng.normal(mean, 1, h)), segment(rng.normal(mean, 1, h))) for _ in range(n)]


def first_is_better(pairs: list[tuple[Segment, Segment]]) -> np.ndarray:
    return np.array([a.true_return > b.true_return for a, b in pairs])


def test_deterministic_oracle_prefers_the_higher_return(rng: np.random.Generator) -> None:
    pairs = random_pairs(500, rng)
    p = np.array([lab.p for lab in OracleTeacher().label(pairs, rng)])
    assert np.array_equal(p == 1.0, first_is_better(pairs))
    assert set(np.unique(p)) <= {0.0, 1.0}


def test_mistake_rate(rng: np.random.Generator) -> None:
    pairs = random_pairs(6000, rng)
    p = np.array([lab.p for lab in OracleTeacher(eps_mistake=0.2).label(pairs, rng)])
    wrong = np.mean((p == 1.0) != first_is_better(pairs))
    # Binomial(6000, 0.2): the standard deviation is 0.005; allow four of them.
    assert abs(wrong - 0.2) < 0.02


def test_stochastic_teacher_follows_bradley_terry(rng: np.random.Generator) -> None:
    pairs = random_pairs(6000, rng)
    beta = 0.5
    labels = OracleTeacher(beta=beta).label(pairs, rng)
    diff = np.array([a.true_return - b.true_return for a, b in pairs])
    expected = np.mean(1 / (1 + np.exp(-beta * diff)))
    chose_first = np.mean([lab.p == 1.0 for lab in labels])
    assert abs(chose_first - expected) < 0.02
    # Agreement with the true order is well below deterministic but well above chance.
    agree = np.mean(np.array([lab.p == 1.0 for lab in labels]) == (diff > 0))
    assert 0.6 < agree < 0.95


def test_the_stochastic_teachers_mistakes_match_beta_and_grow_as_returns_close(
    rng: np.random.Generator,
) -> None:
    """B-Pref's stochastic teacher (--teacher-beta): it answers wrongly with probability
    sigmoid(-beta |R1 - R2|), so its error rate is what its beta says, and close pairs are
    answered wrongly more often than far ones."""
    pairs = random_pairs(8000, rng)
    gap = np.abs([a.true_return - b.true_return for a, b in pairs])
    for beta in (0.3, 1.0):
        labels = OracleTeacher(beta=beta).label(pairs, rng)
        wrong = (np.array([lab.p == 1.0 for lab in labels])) != first_is_better(pairs)
        expected = float(np.mean(1 / (1 + np.exp(beta * gap))))
        # Binomial over 8000 answers: a standard deviation under 0.006; allow about four.
        assert abs(wrong.mean() - expected) < 0.025, (beta, wrong.mean(), expected)
        close, far = gap < np.quantile(gap, 1 / 3), gap > np.quantile(gap, 2 / 3)
        assert wrong[close].mean() > wrong[far].mean() + 0.1, beta


def test_equal_and_skip_thresholds(rng: np.random.Generator) -> None:
    pairs = random_pairs(3000, rng, mean=0.5)
    r1 = np.array([a.true_return for a, _ in pairs])
    r2 = np.array([b.true_return for _, b in pairs])
    margin = np.mean(np.abs(np.concatenate([r1, r2])))
    teacher = OracleTeacher(eps_equal=0.1, eps_skip=0.5)
    labels = teacher.label(pairs, rng)
    skipped = np.array([lab.p is None for lab in labels])
    equal = np.array([lab.p == 0.5 for lab in labels])
    assert np.array_equal(skipped, np.maximum(r1, r2) < 0.5 * margin)
    expect_equal = (np.abs(r1 - r2) < 0.1 * margin) & ~skipped
    assert np.array_equal(equal & ~skipped, expect_equal)
    assert 0.02 < skipped.mean() < 0.9 and 0.01 < equal.mean() < 0.5


def test_myopic_teacher_weighs_the_end_of_a_clip() -> None:
    early = segment(np.r_[np.full(5, 2.0), np.zeros(5)])  # return 10, earned early
    late = segment(np.r_[np.zeros(5), np.full(5, 1.9)])  # return 9.5, earned late
    rng = np.random.default_rng(0)
    assert OracleTeacher(gamma=1.0).label([(early, late)], rng)[0].p == 1.0
    assert OracleTeacher(gamma=0.8).label([(early, late)], rng)[0].p == 0.0


def test_simulated_human_defaults_bill_time_and_make_mistakes(rng: np.random.Generator) -> None:
    teacher = SimulatedHuman()
    assert teacher.source == "simulated_human" and teacher.seconds_per_label == 5.0
    pairs = [
        (segment(rng.normal(1, 1, 10) + 3), segment(rng.normal(1, 1, 10))) for _ in range(4000)
    ]
    labels = teacher.label(pairs, rng)
    assert all(lab.seconds == 5.0 and lab.source == "simulated_human" for lab in labels)
    wrong = np.mean([lab.p == 0.0 for lab in labels])
    assert abs(wrong - 0.1) < 0.02


def test_make_script_overrides_only_given_knobs() -> None:
    t = make_script("simulated_human", eps_mistake=0.0, beta=None)
    assert t.eps_mistake == 0.0 and math.isinf(t.beta) and t.seconds_per_label == 5.0
    with pytest.raises(KeyError):
        make_script("nobody")


@pytest.mark.parametrize("name", ["oracle", "simulated_human"])
def test_a_scripted_teacher_commits_every_answer_to_the_store(
    name: str, rng: np.random.Generator, tmp_path: Path
) -> None:
    with PreferenceStore(tmp_path / "prefs.sqlite") as store:
        ctx = TeacherContext(store=store, rng=rng, knobs=TeacherKnobs(eps_mistake=0.0))
        teacher = make_teacher(name, ctx)
        pairs = random_pairs(20, rng)
        seg_ids = store.add_segments([s for pair in pairs for s in pair])
        ids = store.add_queries(list(zip(seg_ids[::2], seg_ids[1::2], strict=True)), 0)
        labels = teacher.answer(ids, pairs)
        stored = store.active_labels(ids)
        assert [stored[i].p for i in ids] == [label.p for label in labels]
        assert {label.source for label in stored.values()} == {name}
        assert not store.pending()
        # eps_mistake 0 (given) and beta inf: the higher return wins, whatever else the script
        # adds (the simulated human's "equal" for near-ties, its myopia).
        clear = [i for i, (a, b) in enumerate(pairs) if abs(a.true_return - b.true_return) > 2]
        assert all(labels[i].p == float(first_is_better(pairs)[i]) for i in clear)


def test_the_registry_names_every_teacher_and_the_web_one_needs_its_run(
    rng: np.random.Generator, tmp_path: Path
) -> None:
    assert set(TEACHERS) == {"oracle", "simulated_human", "web"}
    with PreferenceStore(tmp_path / "prefs.sqlite") as store:
        with pytest.raises(ValueError, match="run's folder"):
            make_teacher("web", TeacherContext(store=store, rng=rng))
        web = make_teacher("web", TeacherContext(store, rng, "Hopper-v5", tmp_path))
        assert isinstance(web, WebTeacher) and web.source == "human"


def test_every_teacher_says_what_it_needs_and_only_the_page_person_gets_clip_segments() -> None:
    """The run asks a teacher's needs, never its name: each registered teacher declares
    them, and the segment length follows them (a person on the page: ~1.5 s of simulated
    time; a scripted teacher: 50 steps)."""
    from gapref.feedback.config import FeedbackConfig, segment_length_of
    from gapref.teachers import NEEDS, TEACHERS, needs_of

    assert set(NEEDS) == set(TEACHERS)
    assert [name for name in TEACHERS if needs_of(name).page] == ["web"]
    dt = 0.008  # Hopper-v5's seconds a step
    assert segment_length_of(FeedbackConfig(teacher="web"), dt) == round(1.5 / dt)
    assert segment_length_of(FeedbackConfig(teacher="oracle"), dt) == 50
    assert segment_length_of(FeedbackConfig(teacher=None), dt) == 50
