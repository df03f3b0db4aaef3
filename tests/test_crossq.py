"""CrossQ's critics (gapref.rl.sac with ``crossq=True``): batch renormalisation, the joint
(s, a) / (s', a') batch without target networks, the policy delay, checkpoints, and learning a
known optimum."""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import json  # noqa: E402
import pickle  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from gapref.rl import agent as A  # noqa: E402
from gapref.rl import buffers as B  # noqa: E402
from gapref.rl import losses as L  # noqa: E402
from gapref.rl import sac as S  # noqa: E402
from gapref.rl import spec as SP  # noqa: E402
from gapref.rl.nets import BatchRenorm  # noqa: E402
from gapref.rl.policy import sample_action  # noqa: E402

OBS, ACT = 3, 2
LOW, HIGH = np.array([-2.0, -1.0]), np.array([2.0, 3.0])
CROSSQ = SP.SACConfig(
    actor_hidden=(32, 32),
    critic_hidden=(32, 32),
    batch_size=64,
    lr=3e-3,
    crossq=True,
    policy_delay=3,
    adam_b1=0.5,
    renorm_warmup=2,
)
K = 5
"""Gradient steps per update_many call: actor steps at 0 and 3 with a delay of 3."""


def _spec() -> SP.SACSpec:
    return SP.SACSpec.from_box(OBS, LOW, HIGH, CROSSQ)


def _copy(tree: S.SACState) -> S.SACState:
    return jax.tree.map(jnp.copy, tree)


def _replay(rng: np.random.Generator, rows: int = 200) -> B.Replay:
    act = rng.uniform(LOW, HIGH, size=(rows, ACT))
    return B.replay_add(
        B.replay_init(256, OBS, ACT),
        rng.normal(size=(rows, OBS)),
        act,
        rng.normal(size=rows),
        (rng.random(rows) < 0.1).astype(np.float32),
        rng.normal(size=(rows, OBS)),
    )


def _changed(a: object, b: object) -> bool:
    return any(
        not np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def test_batch_renorm_after_warmup_normalises_as_its_running_statistics_do() -> None:
    """Once warm, a training batch is corrected by r and d to exactly what the running
    statistics give (when r and d are inside their clips); before, it is batch norm."""
    layer = BatchRenorm(momentum=0.9, warmup=50)
    x = jax.random.normal(jax.random.key(0), (256, 4)) * jnp.array([1.0, 2.0, 0.5, 3.0]) + 2.0
    variables = layer.init(jax.random.key(1), x, train=False)
    cold, _ = layer.apply(variables, x, train=True, mutable=["batch_stats"])
    np.testing.assert_allclose(np.asarray(cold.mean(0)), 0.0, atol=1e-4)  # batch norm
    np.testing.assert_allclose(np.asarray(cold.std(0)), 1.0, atol=1e-2)
    for i in range(60):
        batch = jax.random.normal(jax.random.key(2 + i), (256, 4)) * jnp.array([1.0, 2.0, 0.5, 3.0])
        _, stats = layer.apply(variables, batch + 2.0, train=True, mutable=["batch_stats"])
        variables = {"params": variables["params"], **stats}
    stats = variables["batch_stats"]
    np.testing.assert_allclose(np.asarray(stats["mean"]), 2.0, atol=0.2)
    np.testing.assert_allclose(np.asarray(stats["var"]), [1.0, 4.0, 0.25, 9.0], rtol=0.2)
    warm, _ = layer.apply(variables, x, train=True, mutable=["batch_stats"])
    np.testing.assert_allclose(
        np.asarray(warm), np.asarray(layer.apply(variables, x, train=False)), atol=1e-4
    )


def _train_eval_gap(state: S.SACState, spec: SP.SACSpec, batch: B.Batch) -> float:
    """How far the Q the actor climbs (running statistics) is from the Q the critics are
    fitted as (the statistics of the Bellman loss's joint (s, a), (s', a') batch)."""
    next_act, _ = sample_action(spec, state.actor_params, batch.next_obs, jax.random.key(3))
    rows = jnp.concatenate(
        [
            jnp.concatenate([batch.obs, batch.act], -1),
            jnp.concatenate([batch.next_obs, next_act], -1),
        ]
    )
    variables = state.critic_params | state.critic_stats
    fitted, _ = spec.critic.apply(variables, rows, train=True, mutable=["batch_stats"])
    followed = spec.critic.apply(variables, rows, train=False)
    return float(jnp.abs(fitted - followed).max())


def test_warm_critics_give_the_actor_the_q_they_are_fitted_as(rng: np.random.Generator) -> None:
    """Before warm-up the actor climbs a Q (running statistics) other than the one the
    Bellman loss fits (batch statistics); once warm the two agree."""
    replay = _replay(rng)
    gaps = {}
    for warmup in (10, 10_000):
        config = dataclasses.replace(CROSSQ, renorm_warmup=warmup)
        spec = SP.SACSpec.from_box(OBS, LOW, HIGH, config)
        state, _ = A.update_many(
            S.init_state(spec, jax.random.key(0)), replay, jax.random.key(1), 1000
        )
        batch = B.sample_batch(replay, jax.random.key(2), config.batch_size)
        gaps[warmup] = _train_eval_gap(state, spec, batch)
    assert gaps[10] < 1e-3 < 0.05 < gaps[10_000]


def test_the_default_critics_are_warm_for_most_of_a_run() -> None:
    """The grids' runs are 100k steps and the demo's 50k: the default learner's critics must
    leave plain batch normalisation early in both (SBX's 100,000 never did)."""
    from gapref.config import TrainConfig, train_config

    default = train_config().sac
    warm_at = TrainConfig().learning_starts + default.renorm_warmup
    assert default.crossq and warm_at <= 0.2 * 100_000 and warm_at <= 0.5 * 50_000


def test_critic_loss_moves_only_the_critics_and_updates_their_statistics(
    rng: np.random.Generator,
) -> None:
    spec = _spec()
    state = S.init_state(spec, jax.random.key(0))
    assert state.critic_stats  # a SAC's are empty: {}
    batch = B.sample_batch(_replay(rng), jax.random.key(1), CROSSQ.batch_size)
    grad = partial(jax.jit, static_argnames=("spec",))
    (critic_g, actor_g, alpha_g), (metrics, stats) = grad(
        jax.grad(L.crossq_critic_loss, argnums=(0, 2, 3), has_aux=True)
    )(
        state.critic_params,
        state.critic_stats,
        state.actor_params,
        jnp.asarray(-0.3),
        batch,
        jax.random.key(3),
        spec=spec,
    )
    leaves = jax.tree.leaves
    assert any(np.abs(np.asarray(g)).max() > 0 for g in leaves(critic_g))
    assert all(np.abs(np.asarray(g)).max() == 0 for g in leaves(actor_g) + leaves(alpha_g))
    assert _changed(stats, state.critic_stats)
    assert np.isfinite(float(metrics["critic_loss"]))


def test_the_actor_moves_every_policy_delay_steps_and_no_target_network_moves(
    rng: np.random.Generator,
) -> None:
    spec = _spec()
    replay = _replay(rng)
    state = S.init_state(spec, jax.random.key(0))
    target = _copy(state).target_critic_params
    moved = []
    for i in range(K):
        before = _copy(state)
        batch = B.sample_batch(replay, jax.random.key(10 + i), CROSSQ.batch_size)
        state, metrics = S.update(state, batch, jax.random.key(20 + i))
        assert _changed(before.critic_params, state.critic_params)
        assert _changed(before.critic_stats, state.critic_stats)
        moved.append(_changed(before.actor_params, state.actor_params))
        assert float(metrics["actor_updates"]) == float(moved[-1])
    assert moved == [True, False, False, True, False]
    assert not _changed(target, state.target_critic_params)


@pytest.mark.parametrize("with_labels", [False, True])
def test_update_many_equals_single_updates_with_the_same_keys(
    rng: np.random.Generator, with_labels: bool
) -> None:
    spec = _spec()
    replay = _replay(rng)
    labeled = None
    if with_labels:
        labeled = B.LabeledStates.from_arrays(
            rng.normal(size=(20, OBS)), rng.normal(size=(30, OBS)), rng.uniform(-1, 1, (30, ACT))
        )
    state0 = S.init_state(spec, jax.random.key(0))
    key = jax.random.key(7)
    many, metrics = A.update_many(_copy(state0), replay, key, K, labeled)
    single = _copy(state0)
    for i in range(K):
        sample_key, update_key = A.step_keys(key, i)
        batch = B.sample_batch(replay, sample_key, CROSSQ.batch_size)
        pref = None
        if labeled is not None:
            pref_key = jax.random.fold_in(sample_key, 1)
            pref = B.sample_preference_batch(labeled, pref_key, CROSSQ.batch_size)
        single, _ = S.update(single, batch, update_key, pref)
    for a, b in zip(jax.tree.leaves(many), jax.tree.leaves(single), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)
    # Actor metrics are the mean over the 2 steps that moved the actor, not diluted by 5.
    assert float(metrics["actor_updates"]) == 2.0
    assert float(metrics["alpha"]) == pytest.approx(float(jnp.exp(many.log_alpha)), rel=0.05)


def test_a_crossq_checkpoint_resumes_exactly_and_a_sac_one_without_stats_loads(
    rng: np.random.Generator,
) -> None:
    replay = _replay(rng)
    first = A.SAC(OBS, LOW, HIGH, CROSSQ, jax.random.key(0))
    first.update_many(replay, K)
    resumed = A.SAC(OBS, LOW, HIGH, CROSSQ, jax.random.key(99))
    resumed.load_state_dict(pickle.loads(pickle.dumps(first.state_dict())))
    for agent in (first, resumed):
        agent.update_many(replay, K)
    assert not _changed(first.state, resumed.state)

    sac = A.SAC(
        OBS,
        LOW,
        HIGH,
        SP.SACConfig(actor_hidden=(32, 32), critic_hidden=(32, 32)),
        jax.random.key(0),
    )
    old = sac.state_dict()
    del old["state"]["critic_stats"]  # as written before CrossQ existed
    sac.load_state_dict(old)
    assert sac.state.critic_stats == {}


def test_crossq_finds_the_optimum_of_a_bandit(rng: np.random.Generator) -> None:
    """As the SAC bandit test: one state, every step terminal, r = -|a - a*|^2."""
    best_act = np.array([1.0, 2.0], np.float32)
    agent = A.SAC(OBS, LOW, HIGH, CROSSQ, jax.random.key(0))
    replay = B.replay_init(256, OBS, ACT)
    obs = np.ones((1, OBS), np.float32)
    terminal = np.ones(1, np.float32)
    warmup, steps = 200, 2000
    act = rng.uniform(LOW, HIGH, size=(1, ACT)).astype(np.float32)
    for t in range(steps):
        reward = -np.square(act - best_act).sum(-1)
        n = 1 if t >= warmup else 0
        replay, next_act, _ = agent.add_update_act(replay, obs, act, reward, terminal, obs, obs, n)
        act = next_act if t >= warmup else rng.uniform(LOW, HIGH, size=(1, ACT)).astype(np.float32)
    found = agent.act(obs, deterministic=True)[0]
    assert np.abs((found - best_act) / ((HIGH - LOW) / 2)).max() < 0.1, found


def test_the_default_learner_is_crossq_and_the_papers_networks_run_sac() -> None:
    from gapref.config import TrainConfig, train_config

    default = train_config().sac
    assert default.crossq and default.policy_delay == 3 and default.lr == 1e-3
    assert default == TrainConfig().sac  # the dataclass's own default is the same learner
    paper = train_config(nets="paper")
    assert paper.learner == "sac" and not paper.sac.crossq and paper.sac.lr == 3e-4
    assert paper.sac.critic_hidden == (64,) and paper.sac.policy_delay == 1
    chosen = train_config(learner="sac", lr=1e-3).sac
    assert not chosen.crossq and chosen.lr == 1e-3
    crossq_paper = train_config(nets="paper", learner="crossq").sac
    assert crossq_paper.crossq and crossq_paper.actor_hidden == (64, 64)


def test_a_run_keeps_its_learner_when_resumed(tmp_path: Path) -> None:
    """Runs saved by earlier gapref resume as they trained: one saved before --learner existed
    trained with SAC; one saved with learner crossq and lr None (the learner's) gets CrossQ's
    settings back. A new run saves every setting resolved."""
    from gapref.config import resume_config, to_json, train_config

    saved = Path(__file__).parent.parent / "benchmarks/results/learner100k"
    for grid, learner, lr, delay in (
        ("learn100k", "sac", 3e-4, 1),
        ("crossq100k", "crossq", 1e-3, 3),
    ):
        run = tmp_path / grid
        run.mkdir()
        text = (saved / grid / "Hopper-v5/real-reward/s0/config.json").read_text()
        (run / "config.json").write_text(text)
        cfg = resume_config(run)
        assert cfg.learner == learner and cfg.sac.crossq == (learner == "crossq")
        assert cfg.sac.lr == lr and cfg.sac.policy_delay == delay
        assert cfg.method == "real-reward" and not cfg.feedback.uses_preferences
    new = train_config(method="gan-50", learner="sac", lr=1e-3)
    (tmp_path / "config.json").write_text(json.dumps(to_json(new)))
    assert resume_config(tmp_path) == dataclasses.replace(new, out=tmp_path)
