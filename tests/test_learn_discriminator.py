"""The JAX discriminator (gapref.preference.discriminator): accuracy from few labels, eq. 1,
calibration, the literal eq. 6, flagged mistakes, checkpoints, and each model's loss moving only
its own parameters."""

from __future__ import annotations

import os

# One XLA thread, as the project runs it on its two cores (only effective before jax loads).
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import math  # noqa: E402
import pickle  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import toy  # noqa: E402
from gapref.preference.discriminator import Discriminator, DiscriminatorConfig  # noqa: E402
from gapref.preference.discriminator_fns import (  # noqa: E402
    discriminator_loss,
    dropout_noise,
    gan_loss_literal,
)
from gapref.preference.fit import PairData  # noqa: E402
from gapref.preference.reward_fns import bradley_terry_loss  # noqa: E402
from gapref.preference.reward_model import RewardModel, RewardModelConfig  # noqa: E402
from gapref.types import LabeledPairs, Segment  # noqa: E402

W = np.array([1.0, -1.0, 0.5], np.float32)
# The pure losses, jitted: run eagerly, each of their operations would compile on its own.
eq1 = jax.jit(discriminator_loss)
bt = jax.jit(bradley_terry_loss)
literal_eq6 = jax.jit(gan_loss_literal)


def toy_segment(rng: np.random.Generator) -> Segment:
    return toy.toy_segment(rng, W)


def labeled(pairs: list[tuple[Segment, Segment]], rng: np.random.Generator) -> LabeledPairs:
    return toy.labeled(pairs, rng, source="simulated_human")


def toy_pairs(n: int, rng: np.random.Generator) -> list[tuple[Segment, Segment]]:
    return [(toy_segment(rng), toy_segment(rng)) for _ in range(n)]


def test_discriminator_reaches_085_from_50_labels() -> None:
    rng = np.random.default_rng(1)
    disc = Discriminator(3, 1, seed=1)
    train = toy_pairs(50, rng)
    fresh = toy_pairs(1000, rng)
    chance = disc.oracle_accuracy(fresh)
    fit = disc.fit(labeled(train, rng), rng)
    assert fit.num_labels == 50 and fit.num_heldout == 50 and fit.folds == 5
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
    l1, l2, p = jnp.array([2.0, 0.0]), jnp.array([-1.0, 1.0]), jnp.array([1.0, 0.0])

    def log_sigmoid(x: float) -> float:
        return -math.log1p(math.exp(-x))

    log_y_preferred = log_sigmoid(2.0) + log_sigmoid(1.0)
    log_one_minus_y = log_sigmoid(1.0) + log_sigmoid(0.0)  # log(1 - σ(x)) = log σ(-x)
    expected = -(log_y_preferred + log_one_minus_y) / 4
    assert math.isclose(float(eq1((l1, l2), p)), expected, rel_tol=1e-6)
    # A padded third pair (mask 0) changes nothing.
    padded = eq1(
        (jnp.array([2.0, 0.0, 9.0]), jnp.array([-1.0, 1.0, -9.0])),
        jnp.array([1.0, 0.0, 0.0]),
        jnp.array([1.0, 1.0, 0.0]),
    )
    assert math.isclose(float(padded), expected, rel_tol=1e-6)


def test_literal_eq6_is_twice_the_soft_label_cross_entropy() -> None:
    r1, r2 = jnp.array([1.0, -0.5, 0.0]), jnp.array([0.0, 0.5, 0.0])
    y1, y2 = jnp.array([0.9, 0.2, 0.6]), jnp.array([0.3, 0.7, 0.6])
    literal = literal_eq6(r1, r2, y1, y2)
    # By hand for the first pair: P̂12 = σ(1) = 0.7311, P̂21 = 0.2689.
    p12 = 1 / (1 + math.exp(-1))
    hand = -(0.9 * math.log(p12) + 0.1 * math.log(1 - p12)) - (
        0.3 * math.log(1 - p12) + 0.7 * math.log(p12)
    )
    assert math.isclose(float(literal[0]), hand, rel_tol=1e-6)
    soft = (1 + y1 - y2) / 2
    per_pair_ce = jnp.stack([bt(r1[i : i + 1], r2[i : i + 1], soft[i : i + 1]) for i in range(3)])
    np.testing.assert_allclose(np.asarray(literal), 2 * np.asarray(per_pair_ce), atol=1e-6)


def test_literal_label_form_is_the_soft_label() -> None:
    rng = np.random.default_rng(0)
    disc = Discriminator(3, 1, label_form="literal")
    pairs = toy_pairs(20, rng)
    disc.fit(labeled(pairs, rng), rng, max_epochs=5)
    l1, l2 = disc.pair_logits(pairs)
    y1, y2 = 1 / (1 + np.exp(-l1)), 1 / (1 + np.exp(-l2))
    assert np.allclose(disc.label_probability(pairs), (1 + y1 - y2) / 2, atol=1e-6)


def test_ties_are_left_out_and_contradictions_flagged() -> None:
    rng = np.random.default_rng(2)
    pairs = toy_pairs(80, rng)
    data = labeled(pairs, rng)
    flipped = data.p.copy()
    flipped[:4] = 1 - flipped[:4]  # four "tired" answers
    flipped[4:10] = 0.5  # six ties: not training data for eq. 1
    data = LabeledPairs(
        data.obs1, data.act1, data.obs2, data.act2, flipped, data.sources, data.query_ids
    )
    fit = Discriminator(3, 1, seed=2).fit(data, rng)
    assert fit.num_labels == 74
    disc = Discriminator(3, 1, seed=3)
    disc.fit(data, rng)
    flagged = {qid for qid, _, _ in disc.confident_contradictions(data, threshold=0.8)}
    assert len(flagged & {0, 1, 2, 3}) >= 2  # most of the flipped answers are caught
    assert len(flagged - {0, 1, 2, 3}) <= 2  # and few honest ones
    # Judged by the folds that did not learn them instead: the ties are not judged.
    q = fit.out_of_fold_q
    assert q is not None and q.shape == (80,)
    assert np.isnan(q[4:10]).all() and ((q[10:] > 0) & (q[10:] < 1)).all()
    by_folds = {qid for qid, _, _ in disc.confident_contradictions(data, 0.8, q=q)}
    assert len(by_folds & {0, 1, 2, 3}) >= 2 and len(by_folds - {0, 1, 2, 3}) <= 2


def test_state_dict_round_trip_gives_identical_predictions() -> None:
    rng = np.random.default_rng(4)
    data = labeled(toy_pairs(30, rng), rng)
    fresh = toy_pairs(40, rng)
    a = Discriminator(3, 1, seed=0)
    a.fit(data, rng, max_epochs=5)
    state = pickle.loads(pickle.dumps(a.state_dict()))
    assert not any(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(state))
    b = Discriminator(3, 1, seed=1)
    b.load_state_dict(state)
    assert b.fitted and b.temperature == a.temperature
    assert np.array_equal(a.label_probability(fresh), b.label_probability(fresh))
    # Moments and the dropout key came along: the next fit, on the same shuffles, agrees.
    a.fit(data, np.random.default_rng(7), max_epochs=3)
    b.fit(data, np.random.default_rng(7), max_epochs=3)
    assert np.array_equal(np.stack(a.pair_logits(fresh)), np.stack(b.pair_logits(fresh)))
    with pytest.raises(ValueError, match="other sizes"):
        Discriminator(3, 1, hidden=(32,)).load_state_dict(state)


def test_config_and_arguments_build_the_same_discriminator() -> None:
    pairs = toy_pairs(10, np.random.default_rng(5))
    from_config = Discriminator(3, 1, config=DiscriminatorConfig(label_form="literal"))
    from_args = Discriminator(3, 1, label_form="literal")
    assert from_config.config == from_args.config and from_args.label_form == "literal"
    assert np.array_equal(from_config.label_probability(pairs), from_args.label_probability(pairs))
    # An argument given overrides the config's field; the rest stay the config's.
    mixed = Discriminator(3, 1, lr=1e-2, config=DiscriminatorConfig(patience=5))
    assert mixed.config == DiscriminatorConfig(patience=5, lr=1e-2)
    with pytest.raises(ValueError, match="label_form 'soft' is unknown"):
        Discriminator(3, 1, label_form="soft")
    with pytest.raises(ValueError, match="dropout 1.0 is not a rate"):
        Discriminator(3, 1, config=DiscriminatorConfig(dropout=1.0))
    with pytest.raises(ValueError, match="at least two decided"):
        data = labeled(pairs[:3], np.random.default_rng(0))
        ties = LabeledPairs(
            data.obs1, data.act1, data.obs2, data.act2, np.full(3, 0.5, np.float32),
            data.sources, data.query_ids,
        )  # fmt: skip
        from_args.fit(ties, np.random.default_rng(0))


def test_dropout_is_on_in_training_only() -> None:
    noise = np.asarray(dropout_noise(jax.random.key(0), (2000, 128)))
    dropped = noise < np.uint32(0.1 * 2**32)
    assert abs(dropped.mean() - 0.1) < 0.005
    other = np.asarray(dropout_noise(jax.random.key(1), (2000, 128))) < np.uint32(0.1 * 2**32)
    assert abs(np.mean(dropped == other) - (0.9**2 + 0.1**2)) < 0.005  # independent keys
    disc = Discriminator(3, 1)
    x = jnp.asarray(np.random.default_rng(0).normal(size=(8, 10, 4)), jnp.float32)
    logits = jax.jit(disc._spec.logits)
    eval_logits = logits(disc.params, x)
    assert np.array_equal(eval_logits, logits(disc.params, x))  # deterministic
    assert not np.allclose(eval_logits, logits(disc.params, x, jax.random.key(0)))


def test_each_loss_moves_only_its_own_models_parameters() -> None:
    rng = np.random.default_rng(6)
    human = labeled(toy_pairs(30, rng), rng)
    disc = Discriminator(3, 1)
    # test_learn_reward_model's config: the compiled fit is shared when both files run.
    config = RewardModelConfig(ensemble_size=3, hidden=(64, 64), lr=1e-3, batch_size=32)
    reward = RewardModel(3, 1, config=config)
    reward_before = pickle.dumps(reward.state_dict())
    disc.fit(human, rng, max_epochs=5)
    assert pickle.dumps(reward.state_dict()) == reward_before
    # The reward model then fits the discriminator's soft labels (L_g, eq. 6): the labels are
    # constants to it, so the discriminator is left exactly as it was.
    machine_pairs = toy_pairs(20, rng)
    machine = labeled(machine_pairs, rng)
    machine = LabeledPairs(
        machine.obs1, machine.act1, machine.obs2, machine.act2,
        disc.label_probability(machine_pairs).astype(np.float32),
        np.array(["discriminator"] * 20), machine.query_ids,
    )  # fmt: skip
    disc_before = pickle.dumps(disc.state_dict())
    reward.fit(machine, rng, max_epochs=5)
    assert pickle.dumps(disc.state_dict()) == disc_before
    assert pickle.dumps(reward.state_dict()) != reward_before
    # And eq. 1's gradient reaches every one of the discriminator's parameters.
    data = PairData.from_labeled(human)
    idx, mask = jnp.arange(16), jnp.ones(16)
    grads = jax.jit(jax.grad(disc._spec.loss))(disc.params, data, idx, mask, jax.random.key(0))
    assert all(np.any(np.asarray(leaf) != 0.0) for leaf in jax.tree.leaves(grads))
