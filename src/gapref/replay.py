"""Replay buffer of a vector env: transitions for SAC, segments for preference queries.

Rows are laid out time-major, ``row = (t % capacity) * n_envs + env``, so that the H steps of
one env copy's episode can be read back as a segment. The learner samples one flat float32
tensor ``[obs | act | reward | done | next_obs]`` with a single index call; the true reward,
MuJoCo states and episode bookkeeping live beside it, out of the learner's reach.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from gapref.sac import Batch, PreferenceBatch
from gapref.types import LabeledPairs, Segment

RewardFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""Maps obs ``[B, O]`` and act ``[B, A]`` to reward ``[B]`` (no gradient)."""


class NoSegmentsError(RuntimeError):
    """The buffer holds no stretch of experience that fits a segment."""


class ReplayBuffer:
    """Fixed-capacity circular buffer of ``capacity`` vector steps of ``n_envs`` copies."""

    def __init__(
        self,
        capacity: int,
        n_envs: int,
        obs_dim: int,
        act_dim: int,
        state_dim: int,
        device: torch.device,
    ) -> None:
        self.capacity, self.n_envs = capacity, n_envs
        self.obs_dim, self.act_dim = obs_dim, act_dim
        o, a = obs_dim, act_dim
        self._obs = slice(0, o)
        self._act = slice(o, o + a)
        self._reward = o + a
        self._done = o + a + 1
        self._next_obs = slice(o + a + 2, 2 * o + a + 2)
        rows = capacity * n_envs
        self.data = torch.zeros(rows, 2 * o + a + 2, dtype=torch.float32, device=device)
        self.true_reward = np.zeros(rows, dtype=np.float32)
        self.terminated = np.zeros(rows, dtype=bool)
        self.episode_step = np.zeros(rows, dtype=np.int64)
        self.sim_state = np.zeros((rows, state_dim), dtype=np.float64)
        self.steps_added = 0  # vector steps ever added
        self.device = device

    @property
    def size(self) -> int:
        """Vector steps currently held."""
        return min(self.steps_added, self.capacity)

    def __len__(self) -> int:
        """Transitions currently held."""
        return self.size * self.n_envs

    def add(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        reward: np.ndarray,
        true_reward: np.ndarray,
        terminated: np.ndarray,
        next_obs: np.ndarray,
        sim_state: np.ndarray,
        episode_step: np.ndarray,
    ) -> None:
        """Store one vector step; every argument has a leading ``[n_envs]`` axis.

        ``reward`` is what the learner trains on (the reward model's, or the true one for the
        ``real-reward`` method); ``true_reward`` is kept for the oracle and evaluation only.
        """
        t = self.steps_added % self.capacity
        rows = slice(t * self.n_envs, (t + 1) * self.n_envs)
        block = np.concatenate(
            [obs, act, reward[:, None], terminated[:, None], next_obs], axis=1, dtype=np.float32
        )
        self.data[rows] = torch.from_numpy(block)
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
            "data": self.data[:n].clone(),
            "true_reward": self.true_reward[:n].copy(),
            "terminated": self.terminated[:n].copy(),
            "episode_step": self.episode_step[:n].copy(),
            "sim_state": self.sim_state[:n].copy(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        if (state["capacity"], state["n_envs"]) != (self.capacity, self.n_envs):
            raise ValueError("the checkpoint's replay buffer has another shape than this run's")
        n = int(state["data"].shape[0])  # type: ignore[attr-defined]
        self.data[:n] = state["data"]  # type: ignore[assignment]
        self.true_reward[:n] = np.asarray(state["true_reward"])
        self.terminated[:n] = np.asarray(state["terminated"])
        self.episode_step[:n] = np.asarray(state["episode_step"])
        self.sim_state[:n] = np.asarray(state["sim_state"])
        self.steps_added = int(state["steps_added"])  # type: ignore[call-overload]

    def sample(self, batch_size: int, generator: torch.Generator) -> Batch:
        """Uniform minibatch of transitions for SAC."""
        idx = torch.randint(len(self), (batch_size,), generator=generator, device=self.device)
        rows = self.data[idx]
        return Batch(
            obs=rows[:, self._obs],
            act=rows[:, self._act],
            reward=rows[:, self._reward],
            done=rows[:, self._done],
            next_obs=rows[:, self._next_obs],
        )

    def sample_obs_act(
        self, n: int, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Up to ``n`` random stored obs ``[n, O]`` and act ``[n, A]`` (to set a reward scale)."""
        idx = torch.randint(
            len(self), (min(n, len(self)),), generator=generator, device=self.device
        )
        rows = self.data[idx]
        return rows[:, self._obs], rows[:, self._act]

    @torch.no_grad()
    def relabel(self, reward_fn: RewardFn, chunk: int = 65536) -> None:
        """Overwrite the learner's reward of every stored transition with ``reward_fn``."""
        for start in range(0, len(self), chunk):
            rows = self.data[start : start + chunk]
            rows[:, self._reward] = reward_fn(rows[:, self._obs], rows[:, self._act])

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
        data = self.data[torch.as_tensor(rows, device=self.device)].cpu().numpy()
        obs, act = data[:, self._obs], data[:, self._act]
        true_reward = self.true_reward[rows]
        sim_state = self.sim_state[rows]
        pad = length - real_len
        if pad:
            # Hold the terminal state: next_obs of the last real step, zero action.
            terminal_obs = data[-1, self._next_obs]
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


class LabeledStates:
    """States of labeled segments, split by preference, for the eq. 8 actor term.

    From each decided pair the preferred segment gives its states; the other gives its states
    and the actions taken. "Equal" pairs give nothing.
    """

    def __init__(self, data: LabeledPairs, device: torch.device) -> None:
        first = data.p > 0.5
        second = data.p < 0.5

        def steps(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(a.reshape(-1, a.shape[-1]), dtype=torch.float32, device=device)

        self.preferred_obs = steps(np.concatenate([data.obs1[first], data.obs2[second]]))
        self.nonpreferred_obs = steps(np.concatenate([data.obs2[first], data.obs1[second]]))
        self.nonpreferred_act = steps(np.concatenate([data.act2[first], data.act1[second]]))
        self.device = device

    def __len__(self) -> int:
        return int(self.preferred_obs.shape[0])

    def sample(self, batch_size: int, generator: torch.Generator) -> PreferenceBatch:
        i = torch.randint(len(self), (batch_size,), generator=generator, device=self.device)
        j = torch.randint(
            self.nonpreferred_obs.shape[0], (batch_size,), generator=generator, device=self.device
        )
        return PreferenceBatch(
            preferred_obs=self.preferred_obs[i],
            nonpreferred_obs=self.nonpreferred_obs[j],
            nonpreferred_act=self.nonpreferred_act[j],
        )
