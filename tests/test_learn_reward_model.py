"""The JAX reward model (gapref.preference.reward_model) and the shared fit loop (its .fit):
it learns a preference ordering from a few hundred oracle labels; the loop stops early and keeps
the best parameters; relabelling on the device equals the numpy reward; checkpoints round-trip;
each member's loss moves only that member."""

from __future__ import annotations

import os

# One XLA thread, as the project runs it on its two cores (only effective before jax loads).
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import math  # noqa: E402
import pickle  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from functools import partial  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
import pytest  # noqa: E402

import toy  # noqa: E402
from gapref.preference import fit as F  # noqa: E402
from gapref.preference.reward_fns import (  # noqa: E402
    bradley_terry_loss,
    member_rewards_chunk,
    reward_fn,
)
from gapref.preference.reward_model import RewardModel, RewardModelConfig  # noqa: E402
from gapref.preference.warm_start import intrinsic_targets  # noqa: E402
from gapref.types import LabeledPairs, Segment  # noqa: E402

W = np.array([1.0, -2.0, 0.5], np.float32)
# One config for every test but the positional-argument one, so that each jitted function
# compiles once per test process (compiling, not running, is what these tests spend time on).
# It is the torch test's 300-label model: 3 members of 64 64, lr 1e-3, minibatches of 32.
CONFIG = RewardModelConfig(ensemble_size=3, hidden=(64, 64), lr=1e-3, batch_size=32)
# The pure loss, jitted: run eagerly, each of its operations would compile on its own.
bt = jax.jit(bradley_terry_loss)


def toy_segment(rng: np.random.Generator) -> Segment:
    return toy.toy_segment(rng, W, act_bonus=0.5)


def labeled(pairs: list[tuple[Segment, Segment]], rng: np.random.Generator) -> LabeledPairs:
    return toy.labeled(pairs, rng)


def toy_pairs(n: int, rng: np.random.Generator) -> list[tuple[Segment, Segment]]:
    return [(toy_segment(rng), toy_segment(rng)) for _ in range(n)]


def transitions(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` toy transitions: obs ``[n, 3]``, act ``[n, 1]`` float32."""
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    return obs, rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)


def test_bradley_terry_loss_matches_hand_computation() -> None:
    r1, r2, p = jnp.array([2.0, 0.0]), jnp.array([1.0, 0.0]), jnp.array([1.0, 0.5])
    # Pair 1: -log σ(1); pair 2: -(0.5 log 0.5 + 0.5 log 0.5) = log 2.
    expected = (-math.log(1 / (1 + math.exp(-1))) + math.log(2)) / 2
    assert math.isclose(float(bt(r1, r2, p)), expected, rel_tol=1e-6)


def test_a_noise_aware_likelihood_bounds_what_a_contradicting_label_costs() -> None:
    noisy = jax.jit(partial(bradley_terry_loss, noise=0.1))
    # P̂ = 0.9 σ(x) + 0.05: at x = 0 it is 1/2 whatever the label; at x = 1, -log(0.9 σ(1) + 0.05).
    r1, r2, p = jnp.array([0.0, 1.0]), jnp.array([0.0, 0.0]), jnp.array([0.0, 1.0])
    sig = 1 / (1 + math.exp(-1))
    expected = (math.log(2) - math.log(0.9 * sig + 0.05)) / 2
    assert math.isclose(float(noisy(r1, r2, p)), expected, rel_tol=1e-5)
    # A label against an r̂ sure by a margin of 50: plain eq. 5 charges ~50, the noisy one at
    # most -log(0.05), and its gradient there all but vanishes: one slip cannot drag r̂ far.
    far, label = jnp.array([50.0]), jnp.array([0.0])
    assert float(bt(far, jnp.zeros(1), label)) > 49.0
    assert math.isclose(float(noisy(far, jnp.zeros(1), label)), -math.log(0.05), rel_tol=1e-4)
    pull = jax.grad(lambda x: noisy(x, jnp.zeros(1), label))(far)
    assert abs(float(pull[0])) < 1e-6
    # ε = 0 is plain eq. 5.
    zero = jax.jit(partial(bradley_terry_loss, noise=0.0))
    assert math.isclose(float(zero(r1, r2, p)), float(bt(r1, r2, p)), rel_tol=1e-6)


def test_bradley_terry_padding_and_weights_mean_what_they_say() -> None:
    r1, r2 = jnp.array([[2.0, -1.0, 5.0], [0.5, 1.0, -3.0]]), jnp.zeros((2, 3))
    p, w = jnp.array([1.0, 0.0, 0.5]), jnp.array([2.0, 0.5, 7.0])
    # Masking the third pair out equals leaving it out.
    masked = bt(r1, r2, p, w, jnp.array([1.0, 1.0, 0.0]))
    dropped = bt(r1[:, :2], r2[:, :2], p[:2], w[:2])
    assert math.isclose(float(masked), float(dropped), rel_tol=1e-6)
    # A weight scales its pair's term; the mean still divides by the number of terms.
    d, p_np = np.asarray(r1 - r2, np.float64), np.asarray(p, np.float64)
    unweighted = np.logaddexp(0.0, d) - p_np * d  # -[p log σ(d) + (1 - p) log σ(-d)]
    expected = float((unweighted * np.asarray(w)).mean())
    assert math.isclose(float(bt(r1, r2, p, w)), expected, rel_tol=1e-6)


def test_reward_model_reaches_ninety_percent_from_three_hundred_labels(
    rng: np.random.Generator,
) -> None:
    model = RewardModel(3, 1, ensemble_size=3, hidden=(64, 64), lr=1e-3, seed=0)
    train = toy_pairs(300, rng)
    fresh = toy_pairs(500, rng)
    before = model.oracle_accuracy(fresh)
    result = model.fit(labeled(train, rng), rng, max_epochs=150, batch_size=32)
    after = model.oracle_accuracy(fresh)
    assert after >= 0.9, (before, after)
    assert result.train_accuracy >= 0.9
    assert result.num_labels == 300
    assert set(result.metrics()) == {
        "reward/loss",
        "reward/train_accuracy",
        "reward/val_accuracy",
        "reward/epochs",
        "reward/num_labels",
    }


def test_reward_is_zero_before_fit_and_normalised_after(rng: np.random.Generator) -> None:
    model = RewardModel(3, 1, config=CONFIG)
    obs, act = transitions(1000, rng)
    assert np.array_equal(model.reward(obs, act), np.zeros(1000, np.float32))
    model.fit(labeled(toy_pairs(40, rng), rng), rng, max_epochs=5)
    model.update_normalisation(obs, act)
    r = model.reward(obs, act)
    assert r.shape == (1000,) and r.dtype == np.float32
    assert abs(float(r.mean())) < 1e-4 and abs(float(r.std()) - 1.0) < 1e-3


@dataclass(frozen=True)
class Quadratic:
    """A one-parameter objective with a known path: SGD pulls x toward ``target`` while early
    stopping watches its distance to ``watched``. From x = 0 with lr 0.1, epoch e (one step)
    ends at x = 3 (1 − 0.8^(e+1)): 0.6, 1.08, 1.464, ...; the watched loss is lowest after
    epoch 1 (x = 1.08) and rises from then on."""

    target: float = 3.0
    watched: float = 1.0
    lr: float = 0.1

    def optimizer(self) -> optax.GradientTransformation:
        return optax.sgd(self.lr)

    def loss(
        self, params: F.Params, data: F.Data, idx: jax.Array, mask: jax.Array, key: jax.Array
    ) -> jax.Array:
        return jnp.square(params["x"] - self.target) * mask.mean()

    def watch_loss(
        self, params: F.Params, data: F.Data, idx: jax.Array, mask: jax.Array
    ) -> jax.Array:
        return jnp.square(params["x"] - self.watched)


def fit_quadratic(patience: int, min_updates: int = 0) -> F.FitOutcome:
    """:class:`Quadratic` fitted from x = 0 for at most 8 one-step epochs."""
    objective = Quadratic()
    params = {"x": jnp.float32(0.0)}
    return F.fit_early_stopped(
        objective,
        params,
        objective.optimizer().init(params),
        {"rows": jnp.zeros(1)},
        np.array([0]),
        np.array([0]),
        np.random.default_rng(0),
        jax.random.key(0),
        max_epochs=8,
        batch_size=1,
        patience=patience,
        min_updates=min_updates,
    )


@pytest.mark.parametrize(("patience", "epochs"), [(3, 5), (100, 8)])
def test_fit_loop_stops_after_patience_and_restores_the_best_parameters(
    patience: int, epochs: int
) -> None:
    outcome = fit_quadratic(patience)
    # Best after epoch 1; patience 3 stops once epoch 4 brought no improvement either.
    assert outcome.best_epoch == 1
    assert outcome.epochs == epochs
    assert math.isclose(float(outcome.params["x"]), 1.08, rel_tol=1e-6)
    assert math.isclose(outcome.best_loss, 0.08**2, rel_tol=1e-4)


@pytest.mark.parametrize(("min_updates", "best", "epochs"), [(4, 3, 7), (20, 7, 8)])
def test_a_burn_in_keeps_the_watched_loss_from_choosing_the_first_epochs(
    min_updates: int, best: int, epochs: int
) -> None:
    # The watched loss is lowest after epoch 1; with a burn-in of 4 one-step epochs it may
    # judge only from epoch 3 on (x = 1.7712), where it only rises: patience 3 stops after
    # epoch 6. A burn-in past max_epochs keeps the last epoch's parameters.
    outcome = fit_quadratic(3, min_updates)
    assert outcome.best_epoch == best
    assert outcome.epochs == epochs
    assert math.isclose(float(outcome.params["x"]), 3 * (1 - 0.8 ** (best + 1)), rel_tol=1e-5)


def test_epoch_minibatches_cover_each_label_once_per_member() -> None:
    perm = np.stack([np.random.default_rng(i).permutation(70) for i in range(3)])
    idx, mask, steps = F.epoch_minibatches(perm, batch_size=32, max_steps=5)
    assert steps == 3 and idx.shape == mask.shape == (5, 3, 32)
    for member in range(3):
        real = idx[:, member][mask[:, member] == 1.0]
        assert np.array_equal(real, perm[member])  # in order, each once, padding masked


def test_relabel_equals_reward_on_the_same_rows(rng: np.random.Generator) -> None:
    model = RewardModel(3, 1, config=CONFIG)
    obs, act = transitions(1000, rng)
    obs_d, act_d = jnp.asarray(obs), jnp.asarray(act)
    # Before the first fit all three say 0.
    assert np.array_equal(np.asarray(model.relabel(obs_d, act_d)), np.zeros(1000))
    assert np.array_equal(
        np.asarray(reward_fn(*model.reward_params(), obs_d, act_d)), np.zeros(1000)
    )
    model.fit(labeled(toy_pairs(40, rng), rng), rng, max_epochs=5)
    model.update_normalisation(obs_d, act_d)  # device arrays, as the buffer holds them
    expected = model.reward(obs, act)
    # 1000 rows in chunks of 256: three whole chunks and a remainder.
    relabelled = model.relabel(obs_d, act_d, chunk=256)
    assert isinstance(relabelled, jax.Array) and relabelled.shape == (1000,)
    np.testing.assert_allclose(np.asarray(relabelled), expected, rtol=1e-5, atol=1e-5)
    direct = reward_fn(*model.reward_params(), obs_d, act_d)
    np.testing.assert_allclose(np.asarray(direct), expected, rtol=1e-5, atol=1e-5)
    assert abs(float(np.mean(expected))) < 1e-4


def test_runes_bonus_is_beta_times_the_members_disagreement_most_where_no_label_was(
    rng: np.random.Generator,
) -> None:
    model = RewardModel(3, 1, config=replace(CONFIG, exploration_bonus=0.5))
    model.fit(labeled(toy_pairs(40, rng), rng), rng, max_epochs=5)
    obs, act = transitions(500, rng)
    model.update_normalisation(obs, act)
    plain = RewardModel(3, 1, config=CONFIG)
    plain.load_state_dict(model.state_dict())
    plain.spread = None  # the same members and scale, without RUNE's statistics
    base = plain.reward(obs, act)
    assert np.array_equal(model.reward(obs, act, bonus=0.0), base)  # beta 0 adds nothing
    # By hand: each member standardised over the buffer, their std, less its mean there.
    params, _, _ = model.reward_params()
    members = np.asarray(member_rewards_chunk(params, np.concatenate([obs, act], -1)), np.float64)
    z = (members - members.mean(1, keepdims=True)) / members.std(1, keepdims=True)
    spread = z.std(0)
    explored = model.reward(obs, act, bonus=0.5)
    np.testing.assert_allclose(explored - base, 0.5 * (spread - spread.mean()), atol=1e-4)
    # Centred: the bonus moves no reward's mean over the buffer it was scaled on.
    assert abs(float(np.mean(explored - base))) < 1e-4
    # The device-side relabel adds the same, and a checkpoint keeps the scale.
    relabelled = model.relabel(jnp.asarray(obs), jnp.asarray(act), 0.5, chunk=128)
    np.testing.assert_allclose(np.asarray(relabelled), explored, rtol=1e-5, atol=1e-5)
    restored = RewardModel(3, 1, config=model.config)
    restored.load_state_dict(pickle.loads(pickle.dumps(model.state_dict())))
    np.testing.assert_array_equal(restored.reward(obs, act, bonus=0.5), explored)
    # The members disagree more on states far from every labeled segment's.
    far = model.reward(10 * obs, act, bonus=0.5) - plain.reward(10 * obs, act)
    assert float(np.mean(far)) > 0.1


def test_runes_beta_decays_per_env_step_and_is_zero_when_off() -> None:
    config = RewardModelConfig(exploration_bonus=0.1, exploration_decay=1e-5)
    assert config.bonus_at(0) == pytest.approx(0.1)
    assert config.bonus_at(100_000) == pytest.approx(0.1 * math.exp(-1), rel=1e-3)
    assert config.bonus_at(200_000) < config.bonus_at(100_000)
    assert RewardModelConfig().bonus_at(50_000) == 0.0


def test_pessimism_pays_less_where_the_members_disagree_and_never_decays(
    rng: np.random.Generator,
) -> None:
    config = replace(CONFIG, pessimism=0.5)
    assert config.bonus_at(0) == config.bonus_at(10**6) == -0.5 and config.uses_spread
    model = RewardModel(3, 1, config=config)
    model.fit(labeled(toy_pairs(40, rng), rng), rng, max_epochs=5)
    obs, act = transitions(500, rng)
    model.update_normalisation(obs, act)
    plain = RewardModel(3, 1, config=CONFIG)
    plain.load_state_dict(model.state_dict())
    plain.spread = None
    beta = config.bonus_at(1000)
    # Centred over the buffer it was scaled on; lower far from every labeled segment.
    assert abs(float(np.mean(model.reward(obs, act, beta) - plain.reward(obs, act)))) < 1e-4
    far = model.reward(10 * obs, act, beta) - plain.reward(10 * obs, act)
    assert float(np.mean(far)) < -0.1
    # RUNE's bonus and pessimism add: beta is their sum.
    both = replace(config, exploration_bonus=0.2, exploration_decay=0.0)
    assert both.bonus_at(5000) == pytest.approx(-0.3)


def test_qpas_augmentations_walk_each_pair_that_many_times_an_epoch(
    rng: np.random.Generator,
) -> None:
    """One epoch on 40 labels (36 trained on, minibatches of 32): 2 Adam steps, and with 4
    cropped copies of each pair 5 (144 rows); the fit still orders the pairs."""
    data = labeled(toy_pairs(40, rng), rng)
    steps = {}
    for copies in (1, 4):
        config = replace(CONFIG, augmentations=copies, crop_min=0.9, patience=1)
        model = RewardModel(3, 1, config=config, seed=0)
        model.fit(data, np.random.default_rng(0), max_epochs=1)
        steps[copies] = int(optax.tree_utils.tree_get(model.opt_state, "count"))
    assert steps == {1: 2, 4: 5}
    model = RewardModel(3, 1, config=replace(CONFIG, augmentations=20, crop_min=0.9), seed=0)
    fit = model.fit(data, rng, max_epochs=20)
    assert fit.train_accuracy > 0.8


def test_state_dict_round_trip_gives_identical_predictions(rng: np.random.Generator) -> None:
    data = labeled(toy_pairs(40, rng), rng)
    obs, act = transitions(500, rng)
    fresh = toy_pairs(50, rng)
    a = RewardModel(3, 1, config=CONFIG, seed=0)
    a.fit(data, rng, max_epochs=5)
    a.update_normalisation(obs, act)
    state = pickle.loads(pickle.dumps(a.state_dict()))
    assert not any(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(state))
    b = RewardModel(3, 1, config=CONFIG, seed=1)
    assert not np.array_equal(a.pair_probabilities(fresh), b.pair_probabilities(fresh))
    b.load_state_dict(state)
    assert b.fitted and (b.mean, b.std) == (a.mean, a.std)
    assert np.array_equal(a.reward(obs, act), b.reward(obs, act))
    assert np.array_equal(a.pair_probabilities(fresh), b.pair_probabilities(fresh))
    # The Adam moments came along: the next fit, on the same shuffles, agrees too.
    a.fit(data, np.random.default_rng(7), max_epochs=3)
    b.fit(data, np.random.default_rng(7), max_epochs=3)
    assert np.array_equal(a.pair_probabilities(fresh), b.pair_probabilities(fresh))
    with pytest.raises(ValueError, match="other sizes"):
        RewardModel(3, 1, config=CONFIG, hidden=(32, 32)).load_state_dict(state)


def test_each_members_loss_moves_only_that_member(rng: np.random.Generator) -> None:
    model = RewardModel(3, 1, config=CONFIG)
    data = F.PairData.from_labeled(labeled(toy_pairs(16, rng), rng))
    idx = jnp.asarray(np.stack([rng.permutation(16)[:8] for _ in range(3)]), jnp.int32)
    grad = jax.jit(jax.grad(model._spec.loss))
    for member in range(3):
        mask = jnp.zeros((3, 8)).at[member].set(1.0)  # only this member's minibatch is real
        grads = grad(model.params, data, idx, mask, jax.random.key(0))
        layers = grads["params"]["members"]
        for name, layer in layers.items():
            for kind, leaf in layer.items():
                others = np.delete(np.asarray(leaf), member, axis=0)
                assert np.all(others == 0.0), (name, kind)
                # The output bias adds H·b to both returns: it cancels in R̂1 − R̂2 (eq. 4).
                if (name, kind) != (f"Dense_{len(layers) - 1}", "bias"):
                    assert np.any(np.asarray(leaf[member]) != 0.0), (name, kind)


def test_a_new_label_count_reuses_the_compiled_epoch(rng: np.random.Generator) -> None:
    model = RewardModel(3, 1, config=CONFIG)
    model.fit(labeled(toy_pairs(40, rng), rng), rng, max_epochs=2)
    compiled = F.run_epoch._cache_size()  # type: ignore[attr-defined]
    model.fit(labeled(toy_pairs(47, rng), rng), rng, max_epochs=2)
    assert F.run_epoch._cache_size() == compiled  # type: ignore[attr-defined]


def test_config_and_positional_arguments_build_the_same_model(rng: np.random.Generator) -> None:
    pairs = toy_pairs(20, rng)
    from_config = RewardModel(3, 1, config=RewardModelConfig(ensemble_size=2, hidden=(16,)))
    positional = RewardModel(3, 1, 2, (16,))
    assert from_config.config == positional.config and positional.ensemble_size == 2
    probs = from_config.pair_probabilities(pairs)
    assert probs.shape == (2, 20)
    assert np.array_equal(probs, positional.pair_probabilities(pairs))
    # An argument given overrides the config's field; the rest stay the config's.
    mixed = RewardModel(3, 1, lr=1e-2, config=CONFIG)
    assert mixed.config.lr == 1e-2 and mixed.config.batch_size == CONFIG.batch_size


def test_fit_refuses_no_labels_and_wrong_weights(rng: np.random.Generator) -> None:
    model = RewardModel(3, 1, config=CONFIG)
    data = labeled(toy_pairs(10, rng), rng)
    fields = ("obs1", "act1", "obs2", "act2", "p", "sources", "query_ids")
    empty = LabeledPairs(*(getattr(data, f)[:0] for f in fields))
    with pytest.raises(ValueError, match="at least one labeled pair"):
        model.fit(empty, rng)
    with pytest.raises(ValueError, match="one weight per pair"):
        model.fit(data, rng, weights=np.ones(3))


# --- SURF: temporal cropping and pseudo-labels -------------------------------------------


def test_crop_masks_are_one_window_of_a_common_length_per_pair() -> None:
    from gapref.preference.reward_fns import crop_masks

    masks = np.asarray(crop_masks(jax.random.key(0), (3, 200), 20, 0.7))  # [2, n, B, H]
    lengths = masks.sum(-1)
    assert masks.shape == (2, 3, 200, 20)
    np.testing.assert_array_equal(lengths[0], lengths[1])  # both segments of a pair: one L
    assert lengths.min() >= 14 and lengths.max() == 20 and len(np.unique(lengths)) == 7
    # One contiguous window: the mask rises once and falls at most once.
    steps = np.diff(np.pad(masks, [(0, 0)] * 3 + [(1, 1)]), axis=-1)
    assert ((steps == 1).sum(-1) == 1).all() and ((steps == -1).sum(-1) == 1).all()
    starts = masks.argmax(-1)
    assert (starts[0] != starts[1]).mean() > 0.3  # each segment its own start


def _confidence_on(model: RewardModel, x1: np.ndarray, x2: np.ndarray) -> float:
    r1 = model.segment_returns(x1[..., :3], x1[..., 3:])
    r2 = model.segment_returns(x2[..., :3], x2[..., 3:])
    return float(np.abs(F.sigmoid(r1 - r2) - 0.5).mean())


def test_pseudo_labels_make_the_members_sure_of_the_unlabeled_pairs_they_label() -> None:
    rng = np.random.default_rng(0)
    data = labeled(toy_pairs(10, rng), rng)
    pool = toy_pairs(400, rng)
    x1 = np.stack([np.concatenate([a.obs, a.act], -1) for a, _ in pool])
    x2 = np.stack([np.concatenate([b.obs, b.act], -1) for _, b in pool])
    plain = RewardModel(3, 1, seed=0, config=CONFIG)
    plain.fit(data, np.random.default_rng(1), max_epochs=30)
    surf = RewardModel(3, 1, seed=0, config=replace(CONFIG, pseudo_threshold=0.6))
    surf.fit(data, np.random.default_rng(1), max_epochs=30, unlabeled=(x1, x2))
    # Fitting its own confident answers (entropy minimisation, as SURF's pseudo-labels do)
    # leaves each member surer of the pool than the plain fit on the same 10 labels
    # (measured: mean |P̂ - 1/2| 0.31 against 0.28).
    assert _confidence_on(surf, x1, x2) > _confidence_on(plain, x1, x2) + 0.02
    # And it still orders held-out pairs as the true reward does.
    held = toy_pairs(200, rng)
    assert surf.oracle_accuracy(held) >= 0.8


def test_pseudo_labels_need_unlabeled_pairs_of_the_segments_shape() -> None:
    rng = np.random.default_rng(0)
    data = labeled(toy_pairs(20, rng), rng)
    model = RewardModel(3, 1, seed=0, config=replace(CONFIG, pseudo_threshold=0.9))
    wrong = np.zeros((8, 5, 4), np.float32)  # segments of 5 steps; the labels have another H
    with pytest.raises(ValueError, match="unlabeled pairs need two"):
        model.fit(data, rng, max_epochs=2, unlabeled=(wrong, wrong))


@pytest.mark.parametrize("input_norm", [True, False])
def test_clean_labels_teach_the_order_of_whole_episode_segments(input_norm: bool) -> None:
    # Episodes as long as a segment, each with its own target, the reward carried by
    # features 50x smaller than the velocities beside them: Reacher-v5 as the default segment
    # cuts it. Raw inputs ordered ~0.75 of fresh pairs here (and Reacher's own 0.76).
    rng = np.random.default_rng(0)
    buffer = toy.toy_reacher_buffer(rng, episodes=600)
    train = list(zip(*[iter(buffer.sample_segments(2 * 175, 20, rng))] * 2, strict=True))
    fresh = list(zip(*[iter(buffer.sample_segments(2 * 500, 20, rng))] * 2, strict=True))
    assert all(s.length == 20 for pair in train for s in pair)
    config = RewardModelConfig(input_norm=input_norm)
    model = RewardModel(6, 2, seed=0, config=config)
    model.fit(toy.labeled(train, rng), rng)
    accuracy = model.oracle_accuracy(fresh)
    if input_norm:
        assert accuracy >= 0.9, accuracy
    else:
        assert accuracy < 0.85, accuracy  # the failure standardisation mends


def test_intrinsic_targets_span_minus_one_to_one_and_are_highest_where_states_are_rare() -> None:
    rng = np.random.default_rng(0)
    crowd = rng.normal(scale=0.1, size=(600, 2))
    lone = np.array([[5.0, 5.0], [-4.0, 3.0]])
    target = intrinsic_targets(np.concatenate([crowd, lone]).astype(np.float32), rng)
    assert target.dtype == np.float32 and target.shape == (602,)
    assert np.abs(target).max() == pytest.approx(1.0) and abs(float(target.mean())) < 1e-4
    assert target[-2:].min() > target[:-2].max()  # far from every other state: rarest


def test_a_warm_start_teaches_each_member_the_intrinsic_reward_and_leaves_r_hat_unfitted(
    rng: np.random.Generator,
) -> None:
    obs, act = transitions(1500, rng)
    model = RewardModel(3, 1, config=replace(CONFIG, warm_start=400))
    before = model.member_rewards(obs, act)
    loss = model.warm_start(obs, act, obs, rng)
    target = intrinsic_targets(obs, rng)  # every state is in the reference: no draw matters
    after = model.member_rewards(obs, act)
    corr = lambda r: [float(np.corrcoef(m, target)[0, 1]) for m in r]  # noqa: E731
    assert max(abs(c) for c in corr(before)) < 0.5
    assert min(corr(after)) > 0.8, corr(after)
    assert loss < 0.5 * float(target.var())
    # Unfitted still: the learner's reward is 0 until the first preference fit.
    assert not model.fitted and not model.reward(obs, act).any()
    pairs = toy_pairs(60, rng)
    model.fit(labeled(pairs, rng), rng)  # and that fit goes on from here
    assert model.fitted and model.oracle_accuracy(toy_pairs(200, rng)) > 0.7
