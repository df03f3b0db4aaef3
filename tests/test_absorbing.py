"""Termination as an absorbing state (DESIGN.md): a learned reward must not make
falling free.

A toy task stands in for Hopper: the true reward is +1 per step alive and nothing after a
fall, and the agent can fall at will (the second action coordinate above 0.8 trips it, half
of the time). The fallen state looks like itself (its observation's flag is 1), as a fallen
hopper does. An oracle prefers the segment that stays up longer (segments that reach a fall
are padded with the fallen state, as the replay buffer pads them), a reward model learns from
its labels, and SAC learns on the normalised r̂ alone. r̂ then puts the cost of a fall on the
fallen state; bootstrapping 0 at the fall (gapref 0.1) throws that away, and with every alive
step worth ~0 after normalisation and SAC's entropy term below 0 at its target, staying up
costs and falling is what it learns. Bootstrapping through the absorbing state's r̂ keeps it up.
"""

from __future__ import annotations

import os

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from gapref.preference.reward_model import RewardModel, RewardModelConfig  # noqa: E402
from gapref.rl import agent as A  # noqa: E402
from gapref.rl import buffers as B  # noqa: E402
from gapref.rl import losses as L  # noqa: E402
from gapref.rl import sac as S  # noqa: E402
from gapref.rl import spec as SP  # noqa: E402
from gapref.rl.replay import LearnerReplayBuffer  # noqa: E402
from gapref.types import LabeledPairs  # noqa: E402

HORIZON = 60
SEGMENT = 20
LOW, HIGH = -np.ones(2), np.ones(2)
OBS, ACT = 2, 2
ALIVE = -0.5
"""r̂ of an alive step in the below-average half of a zero-mean r̂ (gapref normalises r̂ to
zero mean over the buffer, so about half of the states a policy visits score below 0)."""
CONFIG = SP.SACConfig(actor_hidden=(64, 64), critic_hidden=(64, 64), batch_size=128, lr=1e-3)


class Trip:
    """n copies of the task; SAME_STEP autoreset, as gapref's vector env does."""

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        self.n, self.rng = n, rng
        self.x = rng.uniform(-1.0, 1.0, size=n)
        self.t = np.zeros(n, np.int64)

    def obs(self) -> np.ndarray:
        return np.stack([self.x, np.zeros(self.n)], 1).astype(np.float32)

    def step(self, act: np.ndarray) -> tuple[np.ndarray, ...]:
        x = np.clip(self.x + 0.2 * act[:, 0], -1.0, 1.0)
        terminated = (act[:, 1] > 0.8) & (self.rng.random(self.n) < 0.5)
        self.t += 1
        truncated = ~terminated & (self.t >= HORIZON)
        final = np.stack([x, terminated.astype(float)], 1).astype(np.float32)
        reward = np.ones(self.n, np.float32)  # +1 for the step taken alive
        done = terminated | truncated
        self.x = np.where(done, self.rng.uniform(-1.0, 1.0, size=self.n), x)
        self.t[done] = 0
        return final, reward, terminated, done


def _random_data(rng: np.random.Generator, steps: int = 3000) -> LearnerReplayBuffer:
    n = 4
    env = Trip(n, rng)
    buffer = LearnerReplayBuffer(steps // n, n, OBS, ACT, OBS)
    episode_step = np.zeros(n, np.int64)
    for _ in range(steps // n):
        obs = env.obs()
        act = rng.uniform(-1.0, 1.0, size=(n, ACT)).astype(np.float32)
        final, reward, terminated, done = env.step(act)
        buffer.add(obs, act, reward, terminated, final, obs.astype(np.float64), episode_step)
        buffer.learner = B.replay_add(buffer.learner, obs, act, reward, terminated, final)
        episode_step = np.where(done, 0, episode_step + 1)
    return buffer


def _oracle_labels(buffer: LearnerReplayBuffer, rng: np.random.Generator, n: int) -> LabeledPairs:
    segments = buffer.sample_segments(2 * n, SEGMENT, rng)
    first, second = segments[:n], segments[n:]
    r1 = np.array([s.true_return for s in first])
    r2 = np.array([s.true_return for s in second])
    return LabeledPairs(
        obs1=np.stack([s.obs for s in first]),
        act1=np.stack([s.act for s in first]),
        obs2=np.stack([s.obs for s in second]),
        act2=np.stack([s.act for s in second]),
        p=np.where(r1 > r2, 1.0, np.where(r1 < r2, 0.0, 0.5)).astype(np.float32),
        sources=np.full(n, "oracle"),
        query_ids=np.arange(n),
    )


def _reward_model(buffer: LearnerReplayBuffer, rng: np.random.Generator) -> RewardModel:
    model = RewardModel(
        OBS, ACT, seed=0, config=RewardModelConfig(ensemble_size=3, hidden=(32, 32))
    )
    model.fit(_oracle_labels(buffer, rng, 300), rng)
    model.update_normalisation(buffer.obs[: len(buffer)], buffer.act[: len(buffer)])
    return model


def _train(absorbing_reward: float, seed: int, steps: int = 4000) -> tuple[float, float]:
    """SAC where every alive step earns ``ALIVE`` and a fall leads to an absorbing state of
    reward ``absorbing_reward`` (0: gapref 0.1's bootstrap of 0). Returns the mean episode
    length reached by the stochastic and the deterministic policy."""
    rng = np.random.default_rng(seed)
    n = 4
    env = Trip(n, rng)
    spec = SP.SACSpec.from_box(OBS, LOW, HIGH, CONFIG)
    state = S.init_state(spec, jax.random.key(seed))
    replay = B.replay_init(steps, OBS, ACT)
    key = jax.random.key(seed + 1)
    for i in range(steps // n):
        obs = env.obs()
        key, sub = jax.random.split(key)
        if i < 250:
            act = rng.uniform(-1.0, 1.0, size=(n, ACT)).astype(np.float32)
        else:
            act = np.asarray(A.act(spec, state.actor_params, jnp.asarray(obs), sub))
        final, reward, terminated, _ = env.step(act)
        held = np.where(terminated, absorbing_reward, 0.0).astype(np.float32)
        replay = B.replay_add(replay, obs, act, reward * ALIVE, terminated, final, held)
        if i >= 50:
            state, _ = A.update_many(state, replay, sub, n)
    lengths = [_episode_length(spec, state, seed, stochastic) for stochastic in (True, False)]
    return lengths[0], lengths[1]


def _episode_length(spec: SP.SACSpec, state: S.SACState, seed: int, stochastic: bool) -> float:
    env = Trip(32, np.random.default_rng(seed + 2))
    alive = np.ones(32, bool)
    length = np.zeros(32)
    key = jax.random.key(seed + 3)
    for _ in range(HORIZON):
        key, sub = jax.random.split(key)
        obs = jnp.asarray(env.obs())
        act = np.asarray(A.act(spec, state.actor_params, obs, sub, deterministic=not stochastic))
        _, _, terminated, _ = env.step(act)
        alive &= ~terminated
        length += alive
    return float(length.mean())


def test_preferences_teach_that_the_fallen_state_is_worse_than_any_alive_one() -> None:
    rng = np.random.default_rng(0)
    buffer = _random_data(rng)
    model = _reward_model(buffer, rng)
    grid = np.linspace(-1.0, 1.0, 5)
    x, a0, a1 = (g.reshape(-1) for g in np.meshgrid(grid, grid, grid))
    alive = model.reward(np.stack([x, 0 * x], 1), np.stack([a0, a1], 1))
    # The absorbing state's own learned reward, on the learner's (normalised) scale.
    assert model.absorbing_reward() < alive.min() - 1.0, (model.absorbing_reward(), alive.min())
    # A relabel gives it to every terminal row, and to no other.
    buffer.relabel(model.relabel, absorbing_reward=model.absorbing_reward())
    column = np.asarray(buffer.learner.absorbing_reward)[: len(buffer)]
    ended = buffer.terminated[: len(buffer)]
    assert ended.any() and np.allclose(column[ended], model.absorbing_reward())
    assert (column[~ended] == 0.0).all()
    buffer.relabel(model.relabel)  # --no-absorbing-states: a fall is worth 0
    assert (np.asarray(buffer.learner.absorbing_reward) == 0.0).all()


def test_the_padding_of_a_fall_and_nothing_else_is_the_absorbing_state() -> None:
    from gapref.preference.reward_fns import absorbing_steps

    rng = np.random.default_rng(0)
    buffer = _random_data(rng)
    segments = buffer.sample_segments(200, SEGMENT, rng)
    x = np.stack([np.concatenate([s.obs, s.act], -1) for s in segments])
    flagged = np.asarray(absorbing_steps(jnp.asarray(x), ACT))
    fell = np.array([s.true_reward[-1] == 0.0 for s in segments])  # padded: reward 0
    assert fell.any() and (~fell).any()
    assert not flagged[~fell].any()
    for seg, steps in zip(np.array(segments, dtype=object)[fell], flagged[fell], strict=True):
        real = int((seg.true_reward > 0).sum())
        assert not steps[:real].any() and steps[real:].all()


def test_a_fall_costs_through_the_absorbing_state_and_is_free_without_it() -> None:
    # Where alive steps score below 0, bootstrapping 0 makes falling the best thing to do;
    # the absorbing state's r̂, as preferences taught it (the test above: far below every
    # alive state; -5 here), makes it the worst.
    old = [_train(0.0, seed=s) for s in range(2)]
    new = [_train(-5.0, seed=s) for s in range(2)]
    print(f"episode length (of {HORIZON}) stochastic, deterministic: 0 {old}, absorbing {new}")
    assert min(min(lengths) for lengths in new) >= 0.9 * HORIZON, new
    assert max(stochastic for stochastic, _ in old) < 0.5 * HORIZON, old


def test_a_terminal_row_bootstraps_through_the_absorbing_value_and_no_other_row_does() -> None:
    spec = SP.SACSpec.from_box(OBS, LOW, HIGH, CONFIG)
    state = S.init_state(spec, jax.random.key(0))
    rng = np.random.default_rng(0)
    obs = jnp.asarray(rng.normal(size=(4, OBS)), jnp.float32)
    act = jnp.asarray(rng.uniform(-1, 1, size=(4, ACT)), jnp.float32)
    terminal = jnp.asarray([1.0, 1.0, 0.0, 0.0])

    def loss(absorbing: list[float]) -> float:
        batch = B.Batch(obs, act, jnp.ones(4), terminal, obs, jnp.asarray(absorbing))
        value, _ = L.critic_loss(
            state.critic_params,
            state.target_critic_params,
            state.actor_params,
            state.log_alpha,
            batch,
            jax.random.key(1),
            spec,
        )
        return float(value)

    q = np.asarray(L.q_values(spec, state.critic_params, obs[:2], act[:2]))  # [2, 2]
    target = 1.0 + CONFIG.gamma * np.array([-2.0, 3.0]) / (1.0 - CONFIG.gamma)
    terminal_part = np.square(q - target).sum(0).sum() / 4
    baseline = loss([0.0, 0.0, 0.0, 0.0])
    q0 = np.square(q - 1.0).sum(0).sum() / 4  # the terminal rows' share at absorbing 0
    np.testing.assert_allclose(
        loss([-2.0, 3.0, 0.0, 0.0]), baseline - q0 + terminal_part, rtol=1e-4
    )
    assert loss([0.0, 0.0, 7.0, -7.0]) == baseline  # not terminal: no absorbing state
