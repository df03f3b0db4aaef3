"""The reward model learns a preference ordering from a few hundred oracle labels."""

from __future__ import annotations

import math

import numpy as np
import torch

import toy
from gapref.reward_model import RewardModel, bradley_terry_loss
from gapref.types import LabeledPairs, Segment

W = np.array([1.0, -2.0, 0.5], np.float32)


def toy_segment(rng: np.random.Generator) -> Segment:
    return toy.toy_segment(rng, W, act_bonus=0.5)


def labeled(pairs: list[tuple[Segment, Segment]], rng: np.random.Generator) -> LabeledPairs:
    return toy.labeled(pairs, rng)


def test_bradley_terry_loss_matches_hand_computation() -> None:
    r1, r2, p = torch.tensor([2.0, 0.0]), torch.tensor([1.0, 0.0]), torch.tensor([1.0, 0.5])
    # Pair 1: -log σ(1); pair 2: -(0.5 log 0.5 + 0.5 log 0.5) = log 2.
    expected = (-math.log(1 / (1 + math.exp(-1))) + math.log(2)) / 2
    assert math.isclose(float(bradley_terry_loss(r1, r2, p)), expected, rel_tol=1e-6)


def test_reward_model_reaches_ninety_percent_from_three_hundred_labels(
    rng: np.random.Generator,
) -> None:
    torch.manual_seed(0)
    model = RewardModel(3, 1, ensemble_size=3, hidden=(64, 64), lr=1e-3)
    train = [(toy_segment(rng), toy_segment(rng)) for _ in range(300)]
    fresh = [(toy_segment(rng), toy_segment(rng)) for _ in range(500)]
    before = model.oracle_accuracy(fresh)
    result = model.fit(labeled(train, rng), rng, max_epochs=150, batch_size=32)
    after = model.oracle_accuracy(fresh)
    assert after >= 0.9, (before, after)
    assert result.train_accuracy >= 0.9
    assert result.num_labels == 300


def test_reward_is_zero_before_fit_and_normalised_after(rng: np.random.Generator) -> None:
    torch.manual_seed(0)
    model = RewardModel(3, 1, ensemble_size=2)
    obs, act = torch.randn(1000, 3), torch.rand(1000, 1)
    assert torch.equal(model.reward(obs, act), torch.zeros(1000))
    model.fit(
        labeled([(toy_segment(rng), toy_segment(rng)) for _ in range(40)], rng), rng, max_epochs=5
    )
    model.update_normalisation(obs, act)
    r = model.reward(obs, act)
    assert abs(float(r.mean())) < 1e-4 and abs(float(r.std()) - 1.0) < 1e-3
