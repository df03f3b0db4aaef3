"""Replay buffer of a vector env, the host's side: segments for preference queries.

Rows are laid out time-major, ``row = (t % capacity) * n_envs + env``, so that the H steps of
one env copy's episode can be read back as a segment. This copy (numpy, no JAX) keeps what
segments and the oracle need: observations and actions, the true reward, MuJoCo states and
episode bookkeeping, out of the learner's reach. The learner's columns (obs, act, reward,
terminal, next_obs) live on the JAX device in the same layout:
:class:`gapref.rl.replay.LearnerReplayBuffer` adds them to this class, so that SAC samples
its minibatches inside its jitted update and a relabel is one batched call.
"""

from __future__ import annotations

import numpy as np

from gapref.types import Segment

HOST_OBS_COLUMNS = ("obs", "act", "next_obs")
"""The host columns a learner's buffer keeps one copy of, in its device arrays."""

_BOOKKEEPING = ("true_reward", "terminated", "episode_step", "sim_state")


class NoSegmentsError(RuntimeError):
    """The buffer holds no stretch of experience that fits a segment."""


class ReplayBuffer:
    """Fixed-capacity circular buffer of ``capacity`` vector steps of ``n_envs`` copies.

    :meth:`add` writes the host columns of one vector step; the learner's rows of the same
    step are the device buffer's (:class:`gapref.rl.replay.LearnerReplayBuffer`).
    """

    def __init__(
        self, capacity: int, n_envs: int, obs_dim: int, act_dim: int, state_dim: int
    ) -> None:
        self.capacity, self.n_envs = capacity, n_envs
        self.obs_dim, self.act_dim = obs_dim, act_dim
        rows = capacity * n_envs
        self.obs = np.zeros((rows, obs_dim), dtype=np.float32)
        self.act = np.zeros((rows, act_dim), dtype=np.float32)
        self.next_obs = np.zeros((rows, obs_dim), dtype=np.float32)
        self.true_reward = np.zeros(rows, dtype=np.float32)
        self.terminated = np.zeros(rows, dtype=bool)
        self.episode_step = np.zeros(rows, dtype=np.int64)
        self.sim_state = np.zeros((rows, state_dim), dtype=np.float64)
        self.steps_added = 0  # vector steps ever added

    @property
    def size(self) -> int:
        """Vector steps currently held."""
        return min(self.steps_added, self.capacity)

    def __len__(self) -> int:
        """Transitions currently held."""
        return self.size * self.n_envs

    @property
    def env_steps(self) -> int:
        """Env steps ever added (every env copy's)."""
        return self.steps_added * self.n_envs

    def transitions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every held transition's (obs ``[N, O]``, act ``[N, A]``, next obs ``[N, O]``),
        views of the buffer's rows: what RIME's warm start and REED's steps learn from."""
        rows = slice(0, len(self))
        return self.obs[rows], self.act[rows], self.next_obs[rows]

    def add(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        true_reward: np.ndarray,
        terminated: np.ndarray,
        next_obs: np.ndarray,
        sim_state: np.ndarray,
        episode_step: np.ndarray,
    ) -> None:
        """Store the host columns of one vector step; each has a leading ``[n_envs]`` axis.

        ``true_reward`` is kept for the oracle and evaluation only; the reward the learner
        trains on lives in the device buffer (see the class docstring).
        """
        t = self.steps_added % self.capacity
        rows = slice(t * self.n_envs, (t + 1) * self.n_envs)
        self.obs[rows] = obs
        self.act[rows] = act
        self.next_obs[rows] = next_obs
        self.true_reward[rows] = true_reward
        self.terminated[rows] = terminated
        self.episode_step[rows] = episode_step
        self.sim_state[rows] = sim_state
        self.steps_added += 1

    def state_dict(self) -> dict[str, object]:
        n = len(self)
        return {
            "capacity": self.capacity,
            "n_envs": self.n_envs,
            "steps_added": self.steps_added,
            **{name: getattr(self, name)[:n].copy() for name in HOST_OBS_COLUMNS + _BOOKKEEPING},
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        if (state["capacity"], state["n_envs"]) != (self.capacity, self.n_envs):
            raise ValueError("the checkpoint's replay buffer has another shape than this run's")
        for name in HOST_OBS_COLUMNS + _BOOKKEEPING:
            column = np.asarray(state[name])
            getattr(self, name)[: len(column)] = column
        self.steps_added = int(state["steps_added"])  # type: ignore[call-overload]

    def sample_obs_act(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Up to ``n`` random stored obs ``[n, O]`` and act ``[n, A]`` (to set a reward scale)."""
        idx = rng.integers(0, len(self), size=min(n, len(self)))
        return self.obs[idx], self.act[idx]

    def sample_segments(
        self, n: int, length: int, rng: np.random.Generator, window: int | None = None
    ) -> list[Segment]:
        """``n`` segments of ``length`` steps from the last ``window`` vector steps.

        A segment never spans two episodes. One that reaches a termination (the robot fell)
        is padded to ``length`` by holding the terminal state with a zero action and zero
        true reward, so that falling early shows as what it is rather than being unsampleable.
        """
        newest = self.steps_added - 1
        oldest = self.steps_added - self.size
        if window is not None:
            oldest = max(oldest, self.steps_added - window)
        starts: list[np.ndarray] = []
        found = 0
        for _ in range(50):
            g = rng.integers(oldest, newest + 1, size=4 * n)
            env = rng.integers(0, self.n_envs, size=4 * n)
            real_len = self._real_length(g, env, length, newest)
            ok = real_len > 0
            starts.append(np.stack([g[ok], env[ok], real_len[ok]], axis=1))
            found += int(ok.sum())
            if found >= n:
                break
        picked = np.concatenate(starts)[:n]
        if len(picked) < n:
            raise NoSegmentsError(
                f"the replay buffer holds no {length}-step stretch of one episode yet "
                f"({self.size} steps stored); collect more experience or shorten the segment"
            )
        return [self._segment(int(g), int(e), int(k), length) for g, e, k in picked]

    def _real_length(self, g: np.ndarray, env: np.ndarray, length: int, newest: int) -> np.ndarray:
        """Steps of real experience for segments starting at vector step ``g`` of ``env``.

        ``length`` when the episode runs on, the steps up to a termination when it ends
        inside the segment, and 0 when the segment is unusable (it crosses a time-limit reset
        or runs past the newest data).
        """
        offsets = np.arange(length)
        steps = g[:, None] + offsets[None, :]
        exists = steps <= newest
        rows = (np.minimum(steps, newest) % self.capacity) * self.n_envs + env[:, None]
        contiguous = exists & (
            self.episode_step[rows] == self.episode_step[rows[:, :1]] + offsets[None, :]
        )
        # Length of the contiguous prefix: index of the first break (or ``length``).
        broken = ~contiguous
        prefix = np.where(broken.any(1), broken.argmax(1), length)
        last_row = rows[np.arange(len(g)), np.maximum(prefix - 1, 0)]
        ended_by_fall = (prefix > 0) & self.terminated[last_row]
        return np.where((prefix == length) | ended_by_fall, prefix, 0)

    def _segment(self, g: int, env: int, real_len: int, length: int) -> Segment:
        steps = g + np.arange(real_len)
        rows = (steps % self.capacity) * self.n_envs + env
        obs, act = self.obs[rows], self.act[rows]
        true_reward = self.true_reward[rows]
        sim_state = self.sim_state[rows]
        pad = length - real_len
        if pad:
            # Hold the terminal state: next_obs of the last real step, zero action.
            terminal_obs = self.next_obs[rows[-1]]
            obs = np.concatenate([obs, np.repeat(terminal_obs[None], pad, 0)])
            act = np.concatenate([act, np.zeros((pad, self.act_dim), np.float32)])
            true_reward = np.concatenate([true_reward, np.zeros(pad, np.float32)])
            sim_state = np.concatenate([sim_state, np.repeat(sim_state[-1:], pad, 0)])
        return Segment(
            obs=np.ascontiguousarray(obs),
            act=np.ascontiguousarray(act),
            true_reward=true_reward,
            sim_state=sim_state,
            start_step=g * self.n_envs + env,
            env_index=env,
        )
