"""The JAX SAC (gapref.rl.sac): loop equivalences, gradient isolation, checkpoints, the
squashed-Gaussian density, the device replay buffer, and learning a known optimum."""

from __future__ import annotations

import os

# One XLA thread, as the project runs it on its two cores (only effective before jax loads).
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import pickle  # noqa: E402
from functools import partial  # noqa: E402
from typing import Any  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from gapref.rl import agent as A  # noqa: E402
from gapref.rl import buffers as B  # noqa: E402
from gapref.rl import exploration as PB  # noqa: E402
from gapref.rl import losses as L  # noqa: E402
from gapref.rl import nets as N  # noqa: E402
from gapref.rl import policy as P  # noqa: E402
from gapref.rl import sac as S  # noqa: E402
from gapref.rl import spec as SP  # noqa: E402
from gapref.rl.nets import MLP, EnsembleMLP  # noqa: E402

OBS, ACT = 3, 2
LOW, HIGH = np.array([-2.0, -1.0]), np.array([2.0, 3.0])
# One config for every test, so that each jitted function compiles once per test process
# (compiling, not running, is what a CPU test of a JAX learner spends its time on). lr 3e-3,
# as the torch learner's bandit test: see test_sac_finds_the_optimum_of_a_bandit.
SMALL = SP.SACConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=64, lr=3e-3)
K = 3
"""Gradient steps per update_many call in these tests (a static argument: one value)."""


def _spec(config: SP.SACConfig = SMALL) -> SP.SACSpec:
    return SP.SACSpec.from_box(OBS, LOW, HIGH, config)


def _copy(tree: S.SACState) -> S.SACState:
    """An independent copy (jitted updates donate their input state)."""
    return jax.tree.map(jnp.copy, tree)


def _filled_replay(rng: np.random.Generator, rows: int = 200, capacity: int = 256) -> B.Replay:
    replay = B.replay_init(capacity, OBS, ACT)
    act = rng.uniform(LOW, HIGH, size=(rows, ACT))
    return B.replay_add(
        replay,
        rng.normal(size=(rows, OBS)),
        act,
        rng.normal(size=rows),
        (rng.random(rows) < 0.1).astype(np.float32),
        rng.normal(size=(rows, OBS)),
    )


def _columns(replay: B.Replay) -> tuple[jax.Array, ...]:
    return replay.obs, replay.act, replay.reward, replay.terminal, replay.next_obs


def _labeled(rng: np.random.Generator) -> B.LabeledStates:
    return B.LabeledStates.from_arrays(
        rng.normal(size=(40, OBS)),
        rng.normal(size=(30, OBS)),
        rng.uniform(LOW, HIGH, size=(30, ACT)),
    )


def _assert_trees_close(a: object, b: object, atol: float = 1e-5) -> None:
    leaves_a, tree_a = jax.tree.flatten(a)
    leaves_b, tree_b = jax.tree.flatten(b)
    assert str(tree_a) == str(tree_b)
    for x, y in zip(leaves_a, leaves_b, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=atol)


# --- networks ------------------------------------------------------------------------------


def test_ensemble_members_differ_and_match_a_plain_mlp_each() -> None:
    net = EnsembleMLP(2, (8,), 1)
    x = jax.random.normal(jax.random.key(0), (5, 4))
    params = jax.jit(net.init)(jax.random.key(1), x)
    out = jax.jit(net.apply)(params, x)
    assert out.shape == (2, 5, 1)
    assert not np.allclose(out[0], out[1])  # independently drawn members
    member = jax.tree.map(lambda p: p[1], params["params"]["members"])
    alone = np.asarray(MLP((8,), 1).apply({"params": member}, x))
    np.testing.assert_allclose(out[1], alone, rtol=1e-6)
    # A batch per member gives the same as the shared batch when the batches agree.
    per_member = np.asarray(net.apply(params, jnp.stack([x, x])))
    np.testing.assert_allclose(per_member, out, rtol=1e-6)


def test_init_is_torch_linear_default() -> None:
    params = jax.jit(MLP((300,), 1).init)(jax.random.key(0), jnp.zeros((1, 50)))["params"]
    for layer, fan_in in (("Dense_0", 50), ("Dense_1", 300)):
        bound = 1.0 / np.sqrt(fan_in)
        for leaf in params[layer].values():
            assert np.abs(leaf).max() <= bound
            assert np.abs(leaf).max() > 0.8 * bound  # uniform over the range, not zeros


# --- (a) N updates in one call = N single updates ------------------------------------------


@pytest.mark.parametrize("with_labels", [False, True])
def test_update_many_equals_single_updates_with_the_same_keys(
    rng: np.random.Generator, with_labels: bool
) -> None:
    spec = _spec()
    replay = _filled_replay(rng)
    labeled = _labeled(rng) if with_labels else None
    state0 = S.init_state(spec, jax.random.key(0))
    key = jax.random.key(7)

    many, metrics = A.update_many(_copy(state0), replay, key, K, labeled)

    single = _copy(state0)
    for i in range(K):
        sample_key, update_key = A.step_keys(key, i)
        batch = B.sample_batch(replay, sample_key, spec.config.batch_size)
        pref = None
        if labeled is not None:
            pref_key = jax.random.fold_in(sample_key, 1)
            pref = B.sample_preference_batch(labeled, pref_key, spec.config.batch_size)
        single, _ = S.update(single, batch, update_key, pref)

    assert int(many.step) == int(single.step) == K
    _assert_trees_close(many, single)
    assert set(metrics) >= {"critic_loss", "actor_loss", "alpha_loss", "alpha", "entropy"}
    assert ("pref_toward" in metrics) == with_labels
    assert all(np.isfinite(np.asarray(v)) for v in metrics.values())


def test_add_update_act_equals_add_then_update_many_then_act(rng: np.random.Generator) -> None:
    spec = _spec()
    replay = _filled_replay(rng)
    state0 = S.init_state(spec, jax.random.key(0))
    obs, next_obs, policy_obs = (rng.normal(size=(2, OBS)).astype(np.float32) for _ in range(3))
    act = rng.uniform(LOW, HIGH, size=(2, ACT)).astype(np.float32)
    reward, terminal = np.array([0.5, -1.0], np.float32), np.array([0.0, 1.0], np.float32)
    key = jax.random.key(3)

    fused_state, fused_replay, fused_act, _ = A.add_update_act(
        _copy(state0),
        jax.tree.map(jnp.copy, replay),
        B.Batch.of(obs, act, reward, terminal, next_obs),
        policy_obs,
        key,
        K,
    )

    update_key, act_key = jax.random.split(key)
    replay = B.replay_add(replay, obs, act, reward, terminal, next_obs)
    state, _ = A.update_many(_copy(state0), replay, update_key, K)
    action = A.act(spec, state.actor_params, policy_obs, act_key)

    _assert_trees_close(fused_state, state)
    _assert_trees_close(fused_replay, replay, atol=0.0)
    np.testing.assert_allclose(fused_act, action, rtol=1e-5, atol=1e-5)


def test_add_update_act_with_no_updates_leaves_the_learner_alone(rng: np.random.Generator) -> None:
    state0 = S.init_state(_spec(), jax.random.key(0))
    obs = np.zeros((2, OBS), np.float32)
    zeros = np.zeros(2, np.float32)
    rows = B.Batch.of(obs, np.zeros((2, ACT), np.float32), zeros, zeros, obs)
    state, replay, _, _ = A.add_update_act(
        _copy(state0), _filled_replay(rng), rows, obs, jax.random.key(1), 0
    )
    _assert_trees_close(state, state0, atol=0.0)
    assert int(replay.size) == 202


# --- (b) each loss moves only its own parameters -------------------------------------------


def _nonzero(tree: object) -> bool:
    return any(np.abs(np.asarray(leaf)).max() > 0 for leaf in jax.tree.leaves(tree))


def test_each_loss_has_gradient_only_toward_its_own_parameters(rng: np.random.Generator) -> None:
    spec = _spec()
    state = S.init_state(spec, jax.random.key(0))
    replay = _filled_replay(rng)
    batch = B.sample_batch(replay, jax.random.key(1), SMALL.batch_size)
    pref = B.sample_preference_batch(_labeled(rng), jax.random.key(2), SMALL.batch_size)
    key = jax.random.key(3)
    log_alpha = jnp.asarray(-0.3)

    # Under jit: run eagerly, every operation of the backward pass compiles on its own.
    grad = partial(jax.jit, static_argnames=("spec",))
    own, actor_g, alpha_g = grad(jax.grad(L.critic_loss, argnums=(0, 2, 3), has_aux=True))(
        state.critic_params,
        state.target_critic_params,
        state.actor_params,
        log_alpha,
        batch,
        key,
        spec=spec,
    )[0]
    assert _nonzero(own) and not _nonzero(actor_g) and not _nonzero(alpha_g)

    for loss, data in ((L.actor_loss, batch.obs), (L.preference_actor_loss, pref)):
        own, critic_g, alpha_g = grad(jax.grad(loss, argnums=(0, 1, 2), has_aux=True))(
            state.actor_params, state.critic_params, log_alpha, data, key, spec=spec
        )[0]
        assert _nonzero(own) and not _nonzero(critic_g) and not _nonzero(alpha_g)

    own, entropy_g = jax.grad(L.alpha_loss, argnums=(0, 1), has_aux=True)(
        log_alpha, jnp.asarray(0.7), spec.target_entropy
    )[0]
    assert own != 0 and entropy_g == 0


def test_alpha_loss_raises_alpha_when_entropy_is_below_target() -> None:
    grad = jax.grad(lambda la: L.alpha_loss(la, jnp.asarray(-5.0), -2.0)[0])(jnp.asarray(0.0))
    assert grad < 0  # gradient descent raises log_alpha


# --- (c) a checkpoint resumes exactly ------------------------------------------------------


def test_state_dict_round_trip_makes_the_same_next_update(rng: np.random.Generator) -> None:
    replay = _filled_replay(rng)
    obs = rng.normal(size=(1, OBS)).astype(np.float32)
    act = np.zeros((1, ACT), np.float32)
    reward, terminal = np.ones(1, np.float32), np.zeros(1, np.float32)
    first = A.SAC(OBS, LOW, HIGH, SMALL, jax.random.key(0))
    first.update_many(replay, K)
    saved = pickle.loads(pickle.dumps(first.state_dict()))
    assert all(isinstance(leaf, np.ndarray) for leaf in jax.tree.leaves(saved)), "numpy only"

    resumed = A.SAC(OBS, LOW, HIGH, SMALL, jax.random.key(99))
    resumed.load_state_dict(saved)
    actions, replays = [], []
    for agent in (first, resumed):  # the next updates, the next actions: all the same
        agent.update_many(replay, K)
        mine, action, _ = agent.add_update_act(
            jax.tree.map(jnp.copy, replay), obs, act, reward, terminal, obs, obs, 2
        )  # 2 updates: a traced count, the bandit test's compilation serves
        actions.append((action, agent.act(obs), agent.act(obs, deterministic=True)))
        replays.append(mine)
    np.testing.assert_array_equal(np.array(actions[0]), np.array(actions[1]))
    for a, b in zip(jax.tree.leaves(first.state), jax.tree.leaves(resumed.state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_loading_a_checkpoint_of_other_sizes_is_refused() -> None:
    agent = A.SAC(OBS, LOW, HIGH, SMALL, jax.random.key(0))
    saved = agent.state_dict()
    first_layer = saved["state"]["actor_params"]["params"]["MLP_0"]["Dense_0"]
    first_layer["kernel"] = first_layer["kernel"][:-1]  # as if saved for one obs dim fewer
    with pytest.raises(ValueError, match="other network or action sizes"):
        agent.load_state_dict(saved)


# --- (d) a known optimum -------------------------------------------------------------------


def test_sac_finds_the_optimum_of_a_bandit(rng: np.random.Generator) -> None:
    """One state, every step terminal, r = -|a - a*|^2 with a* = (1, 2) inside the box
    [-2, 2] x [-1, 3] (the middle of each half-range: a tanh-space 0.5 in both dimensions)."""
    best_act = np.array([1.0, 2.0], np.float32)
    agent = A.SAC(OBS, LOW, HIGH, SMALL, jax.random.key(0))
    replay = B.replay_init(256, OBS, ACT)  # wraps around: the newest 256 steps
    obs = np.ones((1, OBS), np.float32)
    terminal = np.ones(1, np.float32)
    warmup, steps = 200, 2000
    act = rng.uniform(LOW, HIGH, size=(1, ACT)).astype(np.float32)
    for t in range(steps):
        reward = -np.square(act - best_act).sum(-1)
        n = 1 if t >= warmup else 0  # a traced count, not a static argument: no recompilation
        replay, next_act, metrics = agent.add_update_act(
            replay, obs, act, reward, terminal, obs, obs, n
        )
        act = next_act if t >= warmup else rng.uniform(LOW, HIGH, size=(1, ACT)).astype(np.float32)
    found = agent.act(obs, deterministic=True)[0]
    # Within 0.1 of the optimum in tanh space (0.2 in this box's units).
    assert np.abs((found - best_act) / ((HIGH - LOW) / 2)).max() < 0.1, found
    # The temperature is tuned down as the policy concentrates on the optimum.
    assert float(metrics["alpha"]) < 0.5


# --- (e) the squashed Gaussian's density ---------------------------------------------------


def test_log_prob_matches_torch_tanh_transformed_normal() -> None:
    torch = pytest.importorskip("torch")
    dist_lib = torch.distributions
    spec = _spec()
    params = S.init_state(spec, jax.random.key(0)).actor_params
    obs = jax.random.normal(jax.random.key(1), (256, OBS)) * 2.0
    act, log_prob = P.sample_action(spec, params, obs, jax.random.key(2))
    mean, log_std = P.pre_tanh_gaussian(spec, params, obs)
    scale, centre = (HIGH - LOW) / 2, (HIGH + LOW) / 2

    def t64(x: object) -> Any:
        return torch.as_tensor(np.asarray(x, np.float64))

    dist = dist_lib.TransformedDistribution(
        dist_lib.Normal(t64(mean), t64(log_std).exp()),
        [dist_lib.TanhTransform(), dist_lib.AffineTransform(t64(centre), t64(scale))],
    )
    expected = dist.log_prob(t64(act)).sum(-1).numpy()
    y = (np.asarray(act) - centre) / scale
    ok = (np.abs(y) < 0.99).all(-1)  # away from tanh saturation, where float32 atanh is lossy
    assert ok.sum() > 128
    np.testing.assert_allclose(np.asarray(log_prob)[ok], expected[ok], atol=2e-3, rtol=1e-4)
    # The density of given actions agrees with the density of the sampled ones.
    again = P.action_log_prob(spec, params, obs, act)
    np.testing.assert_allclose(np.asarray(again)[ok], np.asarray(log_prob)[ok], atol=2e-3)
    assert ((np.asarray(act) >= LOW) & (np.asarray(act) <= HIGH)).all()


def test_an_unbounded_action_space_is_refused_in_one_sentence() -> None:
    with pytest.raises(ValueError, match="bounded box"):
        SP.SACSpec.from_box(OBS, np.array([-np.inf, 0.0]), np.array([np.inf, 1.0]), SMALL)


def test_log_std_is_soft_clamped() -> None:
    spec = _spec()
    params = S.init_state(spec, jax.random.key(0)).actor_params
    obs = 1e4 * jax.random.normal(jax.random.key(1), (64, OBS))
    log_std = np.asarray(P.pre_tanh_gaussian(spec, params, obs)[1])
    assert (log_std >= N.LOG_STD_MIN).all() and (log_std <= N.LOG_STD_MAX).all()


# --- (f) the device replay buffer ----------------------------------------------------------


def test_replay_add_wraps_around_at_capacity() -> None:
    replay = B.replay_init(5, 1, 1)
    for start in (0, 3, 6):  # three vector steps of 3 rows into 5 rows
        rows = np.arange(start, start + 3, dtype=np.float32)
        replay = B.replay_add(
            replay, rows[:, None], -rows[:, None], 10 * rows, rows % 2, rows[:, None] + 0.5
        )
    # Rows 0..8 written in order into slots 0,1,2,3,4,0,1,2,3: the newest win.
    np.testing.assert_array_equal(replay.obs[:, 0], [5, 6, 7, 8, 4])
    np.testing.assert_array_equal(replay.act[:, 0], [-5, -6, -7, -8, -4])
    np.testing.assert_array_equal(replay.reward, [50, 60, 70, 80, 40])
    np.testing.assert_array_equal(replay.terminal, [1, 0, 1, 0, 0])
    np.testing.assert_array_equal(replay.next_obs[:, 0], [5.5, 6.5, 7.5, 8.5, 4.5])
    assert (int(replay.size), int(replay.pos)) == (5, 4)


def test_replay_samples_only_filled_rows_and_relabels_outside(rng: np.random.Generator) -> None:
    replay = _filled_replay(rng, rows=10, capacity=256)
    batch = B.sample_batch(replay, jax.random.key(0), 512)
    stored = {tuple(np.round(r, 5)) for r in np.asarray(replay.obs[:10])}
    assert {tuple(np.round(r, 5)) for r in np.asarray(batch.obs)} <= stored
    relabelled = replay.replace(reward=jnp.full_like(replay.reward, 2.0))
    assert (B.sample_batch(relabelled, jax.random.key(1), 64).reward == 2.0).all()


def test_replay_numpy_round_trip(rng: np.random.Generator) -> None:
    replay = _filled_replay(rng, rows=200, capacity=256)
    replay = B.replay_add(replay, *(jnp.asarray(c[:100]) for c in _columns(_filled_replay(rng))))
    assert (int(replay.size), int(replay.pos)) == (256, 44)  # wrapped
    saved = pickle.loads(pickle.dumps(B.replay_to_numpy(replay)))
    back = B.replay_from_numpy(saved)
    _assert_trees_close(back, replay, atol=0.0)


def test_labeled_states_are_padded_and_only_real_rows_are_sampled(
    rng: np.random.Generator,
) -> None:
    labeled = _labeled(rng)
    assert labeled.preferred_obs.shape == (64, OBS)  # 40 and 30 rows, padded to 64
    batch = B.sample_preference_batch(labeled, jax.random.key(0), 512)
    real = {tuple(np.round(r, 5)) for r in np.asarray(labeled.nonpreferred_obs[:30])}
    assert {tuple(np.round(r, 5)) for r in np.asarray(batch.nonpreferred_obs)} <= real
    assert (np.abs(np.asarray(batch.preferred_obs)).sum(-1) > 0).all()  # no padding drawn
    with pytest.raises(ValueError, match="non-preferred"):
        B.LabeledStates.from_arrays(np.zeros((3, OBS)), np.zeros((0, OBS)), np.zeros((0, ACT)))


def test_state_entropy_reward_is_highest_where_states_are_rare() -> None:
    rng = np.random.default_rng(0)
    crowd = rng.normal(scale=0.1, size=(1000, 2)).astype(np.float32)
    near = 5.0 + rng.normal(scale=0.01, size=(PB.KNN_K, 2))  # k stored states right by (5, 5)
    reference = jnp.asarray(np.concatenate([crowd, near]).astype(np.float32))
    obs = jnp.asarray(np.array([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0], [3.0, -3.0]], np.float32))
    reward = np.asarray(PB.state_entropy_reward(obs, reference))
    assert reward[0] < reward[1] < reward[3]  # farther from the crowd: rarer
    assert reward[2] < reward[1]  # far from the crowd, but k stored states lie right by it
    assert np.isfinite(reward).all()


def test_pre_training_learns_from_the_state_entropy_not_the_stored_reward() -> None:
    rng = np.random.default_rng(0)
    replay = _filled_replay(rng)
    state = S.init_state(_spec(), jax.random.key(0))
    key = jax.random.key(1)
    # The stored reward is scaled by 1000 in one copy: pre-training must not see it.
    loud = replay.replace(reward=replay.reward * 1000.0)
    a, ma = A.update_many(_copy(state), replay, key, K, None)
    b, mb = A.update_many(_copy(state), replay, key, K, None)
    assert float(ma["q_mean"]) == float(mb["q_mean"])
    pre = jax.jit(A._update_many, static_argnums=(3,))
    c, mc = pre(_copy(state), replay, key, K, None, jnp.asarray(True))
    d, md = pre(_copy(state), loud, key, K, None, jnp.asarray(True))
    _assert_trees_close(c.critic_params, d.critic_params)
    e, me = pre(_copy(state), loud, key, K, None, jnp.asarray(False))
    assert float(me["critic_loss"]) > 100 * float(mc["critic_loss"])  # off: the loud reward


def test_reset_critics_keeps_the_actor_and_draws_fresh_critics() -> None:
    sac = A.SAC(OBS, LOW, HIGH, SMALL, jax.random.key(0))
    replay = _filled_replay(np.random.default_rng(0))
    sac.update_many(replay, K)
    actor = _copy(sac.state.actor_params)
    critic = _copy(sac.state.critic_params)
    sac.reset_critics()
    _assert_trees_close(sac.state.actor_params, actor)
    moved = jax.tree.leaves(
        jax.tree.map(lambda x, y: float(jnp.abs(x - y).max()), critic, sac.state.critic_params)
    )
    assert min(moved) > 0.0
    _assert_trees_close(sac.state.target_critic_params, sac.state.critic_params)
