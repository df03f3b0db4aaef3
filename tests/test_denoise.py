"""Learning that survives a noisy person: RIME's label selection (gapref.preference.denoise) finds
labels flipped at a known rate well above chance, its precision and recall are what a count
says, and the store keeps every answer."""

from __future__ import annotations

import os

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import toy  # noqa: E402
from gapref.data.store import PreferenceStore  # noqa: E402
from gapref.preference.denoise import (  # noqa: E402
    RimeStats,
    label_divergence,
    out_of_fold_select,
    rime_select,
    score_selection,
)
from gapref.preference.reward_model import RewardModel, RewardModelConfig  # noqa: E402
from gapref.types import Label, LabeledPairs  # noqa: E402

W = np.array([1.0, -2.0, 0.5], np.float32)
CONFIG = RewardModelConfig(ensemble_size=3, hidden=(64, 64), lr=1e-3, batch_size=32)
FLIP_RATE = 0.2


def flipped_labels(n: int, rng: np.random.Generator) -> tuple[LabeledPairs, np.ndarray, np.ndarray]:
    """``n`` toy pairs answered by the oracle, then a ``FLIP_RATE`` share of the answers
    flipped; the labels, which were flipped, and the true returns' differences."""
    pairs = [(toy.toy_segment(rng, W), toy.toy_segment(rng, W)) for _ in range(n)]
    clean = toy.labeled(pairs, rng, source="simulated_human")
    flipped = rng.random(n) < FLIP_RATE
    noisy = replace(clean, p=np.where(flipped, 1.0 - clean.p, clean.p).astype(np.float32))
    diff = np.array([a.true_return - b.true_return for a, b in pairs])
    return noisy, flipped, diff


def test_precision_and_recall_are_what_a_count_says() -> None:
    p = np.array([1, 1, 0, 0, 1, 0.5, 1, 0], np.float32)
    diff = np.array([2.0, -1.0, -3.0, 1.0, 0.0, 1.0, -2.0, 1.0])  # index 4: a true tie
    person = np.array([True] * 7 + [False])  # the last is the oracle's, not the person's
    aside = np.array([False, True, True, False, True, True, False, True])
    score = score_selection(p, diff, aside, person)
    # The person's wrong labels: 1 (says first, the second is better), 3 and 6; the tie (4),
    # the "equal" answer (5) and the oracle's label (7) are neither right nor wrong.
    assert (score.wrong, score.caught, score.thrown) == (3, 1, 1)  # caught 1, threw away 1
    assert score.precision == 0.5 and abs(score.recall - 1 / 3) < 1e-12


def test_a_label_far_from_a_confident_ensemble_is_flipped_and_a_near_one_kept() -> None:
    stats = RimeStats(kl_max=0.5, kl_var=0.05, count=100, fits=10)
    p_hat = np.array([0.99, 0.99, 0.9999, 0.5, 0.6])
    p = np.array([1.0, 0.0, 0.0, 0.5, 0.0], np.float32)
    kl = label_divergence(p_hat, p)
    selection = rime_select(p_hat, p, stats)
    assert list(selection.flipped) == [2]  # KL 9.2 > -log(1e-3)
    assert 0 in selection.trusted and 3 in selection.trusted  # agreed with; "equal"
    assert list(selection.dropped) == [1]  # KL 4.6: past the threshold, not sure enough
    assert kl[4] < selection.threshold and 4 in selection.trusted


def test_rime_finds_the_flipped_labels_well_above_chance(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    data, flipped, diff = flipped_labels(400, rng)
    model = RewardModel(3, 1, seed=1, config=replace(CONFIG, denoise="rime"))
    first = model.fit(data, np.random.default_rng(0))
    assert first.selection is None  # nothing to judge the labels with before the first fit
    found = []
    for _ in range(3):  # later rounds' fits, on the same labels
        fit = model.fit(data, np.random.default_rng(0))
        assert fit.selection is not None
        found.append(fit.selection)
    last = found[-1]
    aside = np.zeros(len(data), bool)
    aside[last.dropped] = aside[last.flipped] = True
    score = score_selection(data.p, diff, aside, np.ones(len(data), bool))
    # Chance would set aside flipped labels at the flip rate (0.2): it is far above that, and
    # at what the method promises (half of the wrong labels caught at 80% precision).
    assert score.precision >= 0.8, score
    assert score.recall >= 0.5, score
    assert score.wrong == int((flipped & (diff != 0)).sum())
    metrics = fit.metrics()
    assert metrics["denoise/dropped"] == len(last.dropped)
    assert metrics["denoise/flipped"] == len(last.flipped)
    # The fit trained on the trusted and the flipped only.
    assert fit.num_labels == len(last.trusted) + len(last.flipped) < len(data)

    # Nothing is deleted: the store a loop reads its labels from holds every answer as given.
    with PreferenceStore(tmp_path / "prefs.sqlite") as store:
        segments = [toy.toy_segment(rng, W) for _ in range(4)]
        ids = store.add_segments(segments)
        queries = store.add_queries([(ids[0], ids[1]), (ids[2], ids[3])], round=0)
        for query_id, p in zip(queries, (1.0, 0.0), strict=True):
            store.answer(query_id, Label(p=p, source="simulated_human"))
        stored = store.labeled_pairs()
        model.fit(stored, np.random.default_rng(0))
        assert list(store.labeled_pairs().p) == [1.0, 0.0]
        expected = [
            float(segments[0].true_return - segments[1].true_return),
            float(segments[2].true_return - segments[3].true_return),
        ]
        assert np.allclose(store.true_return_differences(queries), expected, atol=1e-4)


def test_out_of_fold_judges_never_saw_the_labels_they_judge() -> None:
    """Each label is judged by fits without it; the second pass's fits also leave out what
    the first pass doubted, and a label the second doubts past the bar sits the fit out."""
    p = np.array([1.0, 0.0] * 10 + [0.5, 0.5], np.float32)  # 20 decided, 2 "equal"
    wrong = {3, 8, 20}  # the judge disagrees with these (20 is "equal": never dropped)
    calls: list[tuple[set[int], set[int]]] = []

    def judge(train: np.ndarray, held: np.ndarray) -> np.ndarray:
        calls.append((set(train.tolist()), set(held.tolist())))
        agree = np.where(p[held] == 0.0, 0.05, 0.95)  # P(first) that agrees with each answer
        return np.where(np.isin(held, list(wrong)), 1.0 - agree, agree)

    selection = out_of_fold_select(p, judge, np.random.default_rng(0), splits=5)
    assert len(calls) == 10  # 5 folds, twice
    for train, held in calls:
        assert not train & held
    held_all = [held for _, held in calls]
    assert set().union(*held_all[:5]) == set(range(len(p)))  # every label judged once a pass
    for train, _ in calls[5:]:  # the second pass leaves out the first pass's doubted labels
        assert not train & {3, 8}
    assert sorted(selection.dropped) == [3, 8] and len(selection.flipped) == 0
    assert 20 in selection.trusted and 21 in selection.trusted


def test_out_of_fold_finds_the_flipped_labels_well_above_chance() -> None:
    rng = np.random.default_rng(2)
    data, flipped, diff = flipped_labels(200, rng)
    model = RewardModel(3, 1, seed=1, config=replace(CONFIG, denoise="out-of-fold"))
    fit = model.fit(data, np.random.default_rng(0))
    selection = fit.selection
    assert selection is not None  # it judges from the first fit on
    aside = np.zeros(len(data), bool)
    aside[selection.dropped] = True
    score = score_selection(data.p, diff, aside, np.ones(len(data), bool))
    assert score.wrong == int((flipped & (diff != 0)).sum())
    # Chance would set aside flipped labels at the flip rate (0.2): its bar (0.1) is
    # cautious, precise far above that, and it finds a third of the flips at the first fit.
    assert score.precision >= 0.8, score
    assert score.recall >= 0.3, score
    assert fit.metrics()["denoise/dropped"] == len(selection.dropped)
    assert fit.num_labels == len(data) - len(selection.dropped)


def test_the_selection_statistics_survive_a_checkpoint() -> None:
    rng = np.random.default_rng(1)
    data, _, _ = flipped_labels(120, rng)
    model = RewardModel(3, 1, seed=1, config=replace(CONFIG, denoise="rime"))
    model.fit(data, np.random.default_rng(0))
    model.fit(data, np.random.default_rng(0))
    again = RewardModel(3, 1, seed=5, config=replace(CONFIG, denoise="rime"))
    again.load_state_dict(model.state_dict())
    assert again.denoiser == model.denoiser and again.denoiser.stats.fits == 2  # type: ignore[attr-defined]


def test_a_denoised_run_marks_each_label_with_its_verdict_and_asks_the_doubted_again(
    tmp_path: Path,
) -> None:
    """A short Hopper run taught by the simulated person with RIME and --reask: after the fits
    every active label carries the last fit's verdict in the store, each answer as the person
    gave it; doubted labels were asked again as queries of their own on the same segments,
    billed within the budget, no pair more than twice; the run logs how the selection did
    against the true return."""
    import json

    from gapref.cli import main

    out = tmp_path / "run"
    argv = ["train", "--env", "Hopper-v5", "--method", "human-100", "--reward-denoise", "rime"]
    argv += ["--nets", "tiny", "--steps", "1000", "--num-envs", "1", "--learning-starts", "200"]
    argv += ["--labels-initial", "40", "--labels-per-round", "20", "--feedback-every", "250"]
    argv += ["--segment-length", "15", "--eval-every", "1000", "--eval-episodes", "1"]
    argv += ["--reward-ensemble", "2", "--log-every", "300", "--no-progress", "--reask", "5"]
    assert main([*argv, "--out", str(out)]) == 0
    with PreferenceStore(out / "prefs.sqlite", readonly=True) as store:
        rows = store.second.with_labels()
        history = store.label_history()
    active = [r for r in rows if r["active"]]
    assert len(active) >= 80
    # The last fit came after the last round: it judged every label but none it never saw.
    assert {r["verdict"] for r in active} <= {"trained", "set aside", "flipped"}
    assert all(r["verdict"] for r in active)
    assert [r["p"] for r in rows] == [h["p"] for h in history]  # answers as given
    metrics = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    scored = [m for m in metrics if "denoise/caught" in m]  # the fits after the first
    assert scored and all(0 <= m["denoise/caught"] <= m["denoise/person_wrong"] for m in scored)
    aside = sum(r["verdict"] != "trained" for r in active)
    assert aside == scored[-1]["denoise/dropped"] + scored[-1]["denoise/flipped"]

    # The re-asks: new queries on stored pairs, each answered, none a third time.
    pairs: dict[tuple[int, int], list[int]] = {}
    for r in active:
        pairs.setdefault((r["seg1"], r["seg2"]), []).append(r["query_id"])
    twice = [ids for ids in pairs.values() if len(ids) == 2]
    reasked = sum(m.get("feedback/reasked", 0) for m in metrics)
    assert reasked > 0 and len(twice) == reasked and max(map(len, pairs.values())) == 2
    assert all(r["round"] > 0 for r in active if r["query_id"] in {ids[1] for ids in twice})
    assert len(active) <= 100  # the budget counts the re-asks
    rounds = [m for m in metrics if "feedback/reask_changed" in m]
    assert all(0 <= m["feedback/reask_changed"] <= m["feedback/reasked"] for m in rounds)
