"""The eq. 8 actor term: toward preferred behaviour, away from non-preferred actions."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gapref.rl.buffers import PreferenceBatch
from gapref.rl.losses import preference_actor_loss, q_values
from gapref.rl.policy import action_log_prob, deterministic_action
from gapref.rl.replay import labeled_states
from gapref.rl.sac import init_state
from gapref.rl.spec import SACConfig, SACSpec
from gapref.types import LabeledPairs

PREFERRED, NON_PREFERRED = -0.5, 0.8
SPEC = SACSpec.from_box(
    1, np.array([-1.0]), np.array([1.0]), SACConfig(actor_hidden=(16,), critic_hidden=(32, 32))
)
OBS = jnp.ones((64, 1))


def toy() -> tuple[dict, dict, PreferenceBatch]:
    """Actor and critic parameters, and a batch whose non-preferred action is NON_PREFERRED."""
    state = init_state(SPEC, jax.random.key(0))
    return state.actor_params, state.critic_params, batch(NON_PREFERRED)


def batch(nonpreferred_action: float) -> PreferenceBatch:
    return PreferenceBatch(OBS, OBS, jnp.full((64, 1), nonpreferred_action))


def zero_critic(critic_params: dict) -> dict:
    """Q = 0 everywhere (the output layer zeroed): only the away term moves the policy."""
    layers = dict(critic_params["params"]["members"])
    last = max(layers, key=lambda name: int(name.split("_")[-1]))
    layers[last] = jax.tree.map(jnp.zeros_like, layers[last])
    return {"params": {"members": layers}}


def quadratic_critic(critic_params: dict) -> dict:
    """The critics fitted to Q(s, a) = -(a - PREFERRED)^2: the soft value favours PREFERRED."""
    act = jnp.linspace(-1, 1, 256)[:, None]
    obs = jnp.ones_like(act)
    target = -jnp.square(act[:, 0] - PREFERRED)
    opt = optax.adam(3e-3)

    @jax.jit
    def step(params: dict, opt_state: optax.OptState) -> tuple[dict, optax.OptState]:
        grad = jax.grad(lambda p: jnp.square(q_values(SPEC, p, obs, act) - target).mean())(params)
        updates, opt_state = opt.update(grad, opt_state)
        return optax.apply_updates(params, updates), opt_state

    opt_state = opt.init(critic_params)
    for _ in range(1500):
        critic_params, opt_state = step(critic_params, opt_state)
    fitted = q_values(SPEC, critic_params, obs, act)
    assert float(jnp.abs(fitted - target).max()) < 0.1, "the toy critic did not fit"
    return critic_params


def mean_action(actor_params: dict) -> float:
    return float(deterministic_action(SPEC, actor_params, jnp.ones((1, 1)))[0, 0])


def descend(
    actor_params: dict,
    critic_params: dict,
    pref: PreferenceBatch,
    log_alpha: float,
    lr: float,
    steps: int,
    floor: float = -3.0,
) -> dict:
    """``steps`` of SGD on the eq. 8 term alone, for the actor's parameters."""
    spec = SACSpec(
        SPEC.obs_dim,
        SPEC.act_low,
        SPEC.act_high,
        SACConfig(actor_hidden=(16,), critic_hidden=(32, 32), log_prob_floor_per_dim=floor),
    )

    @jax.jit
    def step(params: dict, key: jax.Array) -> dict:
        grad = jax.grad(
            lambda p: preference_actor_loss(
                p, critic_params, jnp.asarray(log_alpha), pref, key, spec
            )[0]
        )(params)
        return jax.tree.map(lambda p, g: p - lr * g, params, grad)

    for key in jax.random.split(jax.random.key(1), steps):
        actor_params = step(actor_params, key)
    return actor_params


def mean_log_prob(actor_params: dict, pref: PreferenceBatch) -> float:
    return float(
        action_log_prob(SPEC, actor_params, pref.nonpreferred_obs, pref.nonpreferred_act).mean()
    )


def test_away_term_lowers_the_likelihood_of_non_preferred_actions() -> None:
    actor, critic, _ = toy()
    start = mean_action(actor)
    # A non-preferred action close to what the policy does now: likely, above the floor.
    near = batch(start + 0.1)
    before = mean_log_prob(actor, near)
    # alpha = 0 (log alpha -inf would be nan): a very small temperature, and Q = 0.
    actor = descend(actor, zero_critic(critic), near, log_alpha=-30.0, lr=0.01, steps=30)
    assert before > -3.0 and mean_log_prob(actor, near) < before
    assert mean_action(actor) < start  # moved away from start + 0.1


def test_gradient_signs_of_the_whole_term() -> None:
    """Descent moves the policy toward the preferred action and away from the other."""
    actor, critic, pref = toy()
    start = mean_action(actor)
    actor = descend(actor, quadratic_critic(critic), pref, np.log(0.01), lr=0.02, steps=100)
    end = mean_action(actor)
    assert abs(end - PREFERRED) < abs(start - PREFERRED)
    assert abs(end - NON_PREFERRED) > abs(start - NON_PREFERRED)
    assert abs(end - PREFERRED) < 0.2


def test_the_literal_eq8_term_would_raise_the_non_preferred_likelihood() -> None:
    """Why we do not implement eq. 8 as printed: maximising its D_np term,
    −log(exp(r^ME)/π) = log π − r^ME, makes the non-preferred action *more* likely."""
    actor, _, pref = toy()
    before = mean_log_prob(actor, pref)

    @jax.jit
    def ascend(params: dict) -> dict:
        # r^ME's r̂ has no θ-gradient: the literal objective is log π alone.
        grad = jax.grad(lambda p: mean_log_prob_traced(p, pref))(params)
        return jax.tree.map(lambda p, g: p + 1e-3 * g, params, grad)

    for _ in range(10):
        actor = ascend(actor)
    assert mean_log_prob(actor, pref) > before


def mean_log_prob_traced(actor_params: dict, pref: PreferenceBatch) -> jax.Array:
    return action_log_prob(SPEC, actor_params, pref.nonpreferred_obs, pref.nonpreferred_act).mean()


def test_floor_stops_the_push() -> None:
    actor, critic, _ = toy()
    far = batch(-0.999)
    spec = SACSpec(
        SPEC.obs_dim,
        SPEC.act_low,
        SPEC.act_high,
        SACConfig(actor_hidden=(16,), critic_hidden=(32, 32), log_prob_floor_per_dim=10.0),
    )
    loss, metrics = preference_actor_loss(actor, critic, jnp.log(0.1), far, jax.random.key(0), spec)
    # Every log-density is below a floor of 10: the away term is constant.
    assert float(metrics["pref_away_log_prob"]) == 10.0
    assert bool(jnp.isfinite(loss))


def _pairs(n: int, h: int = 15) -> LabeledPairs:
    rng = np.random.default_rng(n)
    obs = rng.normal(size=(2, n, h, 3)).astype(np.float32)
    act = rng.normal(size=(2, n, h, 1)).astype(np.float32)
    p = np.where(rng.random(n) < 0.5, 1.0, 0.0).astype(np.float32)
    return LabeledPairs(obs[0], act[0], obs[1], act[1], p, np.array(["oracle"] * n), np.arange(n))


def test_a_runs_labeled_states_keep_one_shape_from_its_first_labels_to_its_budget() -> None:
    """30, then 40, then 50 labels of 15 steps: padded to what the budget of 100 fills (2048
    rows) every time, so the updates compile once; the real rows come first, and their count
    is what the batches draw from. Past the budget (a resumed run, say): the next power of 2."""
    shapes, counts = set(), []
    for n in (30, 40, 50):
        labeled = labeled_states(_pairs(n), most_labels=100)
        assert labeled is not None
        shapes.add(labeled.preferred_obs.shape)
        counts.append(int(labeled.preferred_count) + int(labeled.nonpreferred_count))
        real = int(labeled.preferred_count)
        assert not np.any(np.asarray(labeled.preferred_obs[real:]))  # the padding is zeros
    assert shapes == {(2048, 3)} and counts == [2 * 30 * 15, 2 * 40 * 15, 2 * 50 * 15]
    over = labeled_states(_pairs(120), most_labels=100)
    assert over is not None and over.preferred_obs.shape[0] == 2048  # 1800 states
    plain = labeled_states(_pairs(30))
    assert plain is not None and plain.preferred_obs.shape[0] == 512  # 450 states or fewer


def test_no_labeled_states_leave_the_update_as_without_the_term_in_the_labels_shapes() -> None:
    """Before its first decided label a preference run's updates take LabeledStates.none: the
    eq. 8 term is off, every number as with no term at all (to float rounding: XLA fuses the
    two graphs apart), and the shapes are the labels' own, so one compilation of the fused
    update serves the run from its first step."""
    from gapref.rl.agent import SAC, _add_update_act_split
    from gapref.rl.buffers import LabeledStates, replay_init

    obs_dim, act_dim, n = 5, 2, 2  # sizes no other test compiles the update for
    config = SACConfig(actor_hidden=(8,), critic_hidden=(8,), batch_size=16)
    rng = np.random.default_rng(0)
    rows = [rng.normal(size=(n, obs_dim)).astype(np.float32) for _ in range(6)]

    def run(labeled: Sequence[LabeledStates | None]) -> tuple[SAC, list[np.ndarray]]:
        sac = SAC(obs_dim, -np.ones(act_dim), np.ones(act_dim), config, jax.random.key(0))
        replay, acts = replay_init(64, obs_dim, act_dim), []
        for obs, given in zip(rows, labeled, strict=True):
            act = np.tanh(obs[:, :act_dim])
            r = obs[:, 0]
            replay, a, _ = sac.add_update_act(replay, obs, act, r, 0 * r, obs, obs, n, given)
            acts.append(a)
        return sac, acts

    none = LabeledStates.none(128, obs_dim, act_dim)
    without, acts_without = run([None] * 6)
    before = _add_update_act_split._cache_size()  # type: ignore[attr-defined]
    off, acts_off = run([none] * 6)
    for a, b in zip(jax.tree.leaves(without.state), jax.tree.leaves(off.state), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.stack(acts_without), np.stack(acts_off), rtol=1e-5, atol=1e-7)
    states = rng.normal(size=(100, obs_dim))
    labeled = LabeledStates.from_arrays(states, states, rng.uniform(-1, 1, (100, act_dim)), 128)
    run([none] * 3 + [labeled] * 3)
    after = _add_update_act_split._cache_size()  # type: ignore[attr-defined]
    assert after == before + 1  # none, then labels: one compilation
