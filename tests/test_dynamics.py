"""REED's self-predictive steps (gapref.preference.dynamics): the members' layers learn to
predict the next state where the next state follows from (s, a), not where it is noise; the
target takes no gradient; the preference fit still learns on top; the head survives a
checkpoint; a `gapref train --method reed` logs the loss at every fit."""

from __future__ import annotations

import os

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import json  # noqa: E402
import pickle  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import toy  # noqa: E402
from gapref.preference.dynamics import self_predictive_loss  # noqa: E402
from gapref.preference.reward_model import RewardModel, RewardModelConfig  # noqa: E402

W = np.array([1.0, -2.0, 0.5], np.float32)
CONFIG = RewardModelConfig(
    ensemble_size=2, hidden=(64, 64), lr=1e-3, batch_size=32, dynamics_steps=300
)
ROTATION = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.9]], np.float32)


def world(
    n: int, rng: np.random.Generator, noise: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` transitions of a linear system s' = R s + a (or, with ``noise``, of states that
    follow nothing: s' drawn afresh)."""
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
    nxt = obs @ ROTATION.T + np.concatenate([act, act, -act], -1)
    if noise:
        nxt = rng.normal(size=(n, 3))
    return obs, act, nxt.astype(np.float32)


def labels(n: int, rng: np.random.Generator):  # type: ignore[no-untyped-def]
    pairs = [(toy.toy_segment(rng, W), toy.toy_segment(rng, W)) for _ in range(n)]
    return toy.labeled(pairs, rng)


def held_loss(model: RewardModel, transitions: tuple[np.ndarray, ...]) -> float:
    """REED's loss per member on ``transitions`` (every member sees all of them)."""
    assert model.dynamics is not None
    obs, act, nxt = (jnp.asarray(a) for a in transitions)
    n = model.ensemble_size
    x = jnp.broadcast_to(jnp.concatenate([obs, act], -1), (n, *obs.shape[:-1], 4))
    loss = self_predictive_loss(
        model.params, model.dynamics.head, x, jnp.broadcast_to(nxt, (n, *nxt.shape))
    )
    return float(loss) / n


@pytest.fixture(scope="module")
def fitted() -> tuple[RewardModel, float]:
    """A model fitted on 100 labels after REED's steps on the linear world, and REED's loss
    on held-out transitions before those steps."""
    rng = np.random.default_rng(0)
    model = RewardModel(3, 1, seed=0, config=CONFIG)
    before = held_loss(model, world(512, np.random.default_rng(1)))
    model.fit(labels(100, rng), np.random.default_rng(2), transitions=world(4096, rng))
    return model, before


def test_reeds_steps_predict_next_states_that_follow_from_the_state_and_action(
    fitted: tuple[RewardModel, float],
) -> None:
    model, before = fitted
    after = held_loss(model, world(512, np.random.default_rng(1)))
    assert after < before - 0.5  # it learned (a fresh head scores about 0)
    rng = np.random.default_rng(0)
    noise = RewardModel(3, 1, seed=0, config=CONFIG)
    fit = noise.fit(labels(100, rng), np.random.default_rng(2), transitions=world(4096, rng, True))
    assert fit.dynamics_loss is not None and -1.0 <= fit.dynamics_loss <= 1.0
    after_noise = held_loss(noise, world(512, np.random.default_rng(1), noise=True))
    # Where s' follows from (s, a) it is predicted far better than where it is noise: the
    # embedding has not collapsed to a constant (which would predict both perfectly).
    assert after < after_noise - 0.1, (after, after_noise)


def test_the_next_states_embedding_is_a_target_and_takes_no_gradient() -> None:
    model = RewardModel(3, 1, seed=0, config=CONFIG)
    assert model.dynamics is not None
    head = model.dynamics.head
    obs, act, nxt = (jnp.asarray(a)[None].repeat(2, 0) for a in world(16, np.random.default_rng(0)))
    x = jnp.concatenate([obs, act], -1)
    grad = jax.grad(lambda s: self_predictive_loss(model.params, head, x, s))(nxt)
    assert float(jnp.abs(grad).max()) == 0.0
    # ... while the state-action side does move it.
    grad_x = jax.grad(lambda a: self_predictive_loss(model.params, head, a, nxt))(x)
    assert float(jnp.abs(grad_x).max()) > 0.0


def test_the_preference_fit_still_learns_after_reeds_steps(
    fitted: tuple[RewardModel, float],
) -> None:
    rng = np.random.default_rng(3)
    fresh = [(toy.toy_segment(rng, W), toy.toy_segment(rng, W)) for _ in range(300)]
    assert fitted[0].oracle_accuracy(fresh) >= 0.85


def test_no_transitions_or_no_steps_leave_reeds_steps_out() -> None:
    rng = np.random.default_rng(4)
    data = labels(100, rng)
    assert RewardModel(3, 1, seed=0, config=CONFIG).fit(data, rng).dynamics_loss is None
    plain = RewardModel(3, 1, seed=0, config=replace(CONFIG, dynamics_steps=0))
    assert plain.dynamics is None
    assert plain.fit(data, rng, transitions=world(256, rng)).dynamics_loss is None


def test_a_checkpoint_keeps_the_head_so_a_resumed_fit_is_the_same_fit(
    fitted: tuple[RewardModel, float],
) -> None:
    rng = np.random.default_rng(5)
    more, moves = labels(100, rng), world(4096, rng)
    saved = pickle.loads(pickle.dumps(fitted[0].state_dict()))
    runs = [RewardModel(3, 1, seed=s, config=CONFIG) for s in (0, 9)]  # 9: another fresh head
    for model in runs:
        model.load_state_dict(saved)
        model.fit(more, np.random.default_rng(7), transitions=moves)
    for a, b in zip(jax.tree.leaves(runs[0].params), jax.tree.leaves(runs[1].params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    heads = [m.dynamics.head for m in runs if m.dynamics is not None]
    for a, b in zip(*map(jax.tree.leaves, heads), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_a_reed_run_logs_its_loss_at_every_fit(tmp_path: Path) -> None:
    from gapref.cli import main

    out = tmp_path / "run"
    flags = ["--env", "Hopper-v5", "--method", "reed", "--steps", "1200", "--num-envs", "2"]
    flags += ["--learning-starts", "400", "--labels-initial", "20", "--labels-per-round", "10"]
    flags += ["--feedback-every", "400", "--eval-every", "1200", "--eval-episodes", "1"]
    flags += ["--segment-length", "20", "--reward-dynamics-steps", "50", "--nets", "tiny"]
    flags += ["--no-progress"]
    assert main(["train", *flags, "--out", str(out)]) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    fits = [r for r in rows if "reward/num_labels" in r]
    assert [r["step"] for r in fits] == [400, 800, 1200]
    assert all(-1.0 <= r["reward/dynamics_loss"] <= 1.0 for r in fits)
    assert json.loads((out / "config.json").read_text())["reward_dynamics_steps"] == 50
