"""The discriminator (C2): accuracy from few labels, eq. 1, calibration, the literal eq. 6."""

from __future__ import annotations

import math

import numpy as np
import torch

import toy
from gapref.reward_model import bradley_terry_loss, gan_loss_literal
from gapref.teachers.discriminator import Discriminator, discriminator_loss
from gapref.types import LabeledPairs, Segment

W = np.array([1.0, -1.0, 0.5], np.float32)


def toy_segment(rng: np.random.Generator) -> Segment:
    return toy.toy_segment(rng, W)


def labeled(pairs: list[tuple[Segment, Segment]], rng: np.random.Generator) -> LabeledPairs:
    return toy.labeled(pairs, rng, source="simulated_human")


def test_discriminator_reaches_085_from_50_labels() -> None:
    rng = np.random.default_rng(1)
    torch.manual_seed(1)
    disc = Discriminator(3, 1)
    train = [(toy_segment(rng), toy_segment(rng)) for _ in range(50)]
    fresh = [(toy_segment(rng), toy_segment(rng)) for _ in range(1000)]
    chance = disc.oracle_accuracy(fresh)
    fit = disc.fit(labeled(train, rng), rng)
    assert fit.num_labels == 50 and fit.num_heldout == 10
    assert disc.oracle_accuracy(fresh) >= 0.85, chance
    # Calibrated: on confident answers it is right at least as often as it claims.
    q = disc.label_probability(fresh)
    truth = np.array([a.true_return > b.true_return for a, b in fresh])
    confident = (q >= 0.75) | (q <= 0.25)
    assert confident.mean() > 0.3
    assert np.mean((q[confident] > 0.5) == truth[confident]) >= 0.85


def test_eq1_loss_on_hand_values() -> None:
    # Pair 1: the first segment is preferred (ℓ=2 positive, ℓ=-1 negative);
    # pair 2: the second is preferred (ℓ=1 positive, ℓ=0 negative).
    l1, l2, p = torch.tensor([2.0, 0.0]), torch.tensor([-1.0, 1.0]), torch.tensor([1.0, 0.0])

    def log_sigmoid(x: float) -> float:
        return -math.log1p(math.exp(-x))

    log_y_preferred = log_sigmoid(2.0) + log_sigmoid(1.0)
    log_one_minus_y = log_sigmoid(1.0) + log_sigmoid(0.0)  # log(1 - σ(x)) = log σ(-x)
    expected = -(log_y_preferred + log_one_minus_y) / 4
    assert math.isclose(float(discriminator_loss((l1, l2), p)), expected, rel_tol=1e-6)


def test_literal_eq6_is_twice_the_soft_label_cross_entropy() -> None:
    r1, r2 = torch.tensor([1.0, -0.5, 0.0]), torch.tensor([0.0, 0.5, 0.0])
    y1, y2 = torch.tensor([0.9, 0.2, 0.6]), torch.tensor([0.3, 0.7, 0.6])
    literal = gan_loss_literal(r1, r2, y1, y2)
    # By hand for the first pair: P̂12 = σ(1) = 0.7311, P̂21 = 0.2689.
    p12 = 1 / (1 + math.exp(-1))
    hand = -(0.9 * math.log(p12) + 0.1 * math.log(1 - p12)) - (
        0.3 * math.log(1 - p12) + 0.7 * math.log(p12)
    )
    assert math.isclose(float(literal[0]), hand, rel_tol=1e-6)
    soft = (1 + y1 - y2) / 2
    per_pair_ce = torch.stack(
        [bradley_terry_loss(r1[i : i + 1], r2[i : i + 1], soft[i : i + 1]) for i in range(3)]
    )
    assert torch.allclose(literal, 2 * per_pair_ce, atol=1e-6)


def test_literal_label_form_is_the_soft_label() -> None:
    rng = np.random.default_rng(0)
    disc = Discriminator(3, 1, label_form="literal")
    pairs = [(toy_segment(rng), toy_segment(rng)) for _ in range(20)]
    disc.fit(labeled(pairs, rng), rng, max_epochs=5)
    l1, l2 = disc.pair_logits(pairs)
    y1, y2 = 1 / (1 + np.exp(-l1)), 1 / (1 + np.exp(-l2))
    assert np.allclose(disc.label_probability(pairs), (1 + y1 - y2) / 2, atol=1e-6)


def test_ties_are_left_out_and_contradictions_flagged() -> None:
    rng = np.random.default_rng(2)
    torch.manual_seed(2)
    pairs = [(toy_segment(rng), toy_segment(rng)) for _ in range(80)]
    data = labeled(pairs, rng)
    flipped = data.p.copy()
    flipped[:4] = 1 - flipped[:4]  # four "tired" answers
    flipped[4:10] = 0.5  # six ties: not training data for eq. 1
    data = LabeledPairs(
        data.obs1, data.act1, data.obs2, data.act2, flipped, data.sources, data.query_ids
    )
    fit = Discriminator(3, 1).fit(data, rng)
    assert fit.num_labels == 74
    disc = Discriminator(3, 1)
    disc.fit(data, rng)
    flagged = {qid for qid, _, _ in disc.confident_contradictions(data, threshold=0.8)}
    assert len(flagged & {0, 1, 2, 3}) >= 2  # most of the flipped answers are caught
    assert len(flagged - {0, 1, 2, 3}) <= 2  # and few honest ones
