"""Gymnasium MuJoCo envs and the DeepMind Control Suite's (:mod:`gapref.dmc`): vector copies
for training, MuJoCo state capture for re-rendering.

The true reward that ``step`` returns (the env's, or a behaviour's score) goes into the
replay buffer's ``true_reward`` column, which only the oracle teacher and evaluation read;
the learner trains on the reward model's output (see :mod:`gapref.data.replay`).
"""

from __future__ import annotations

import os
from typing import Any

# MuJoCo picks its GL backend when first imported: headless EGL (Mesa) unless told otherwise.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402

from gapref import dmc  # noqa: E402
from gapref.behaviours import Behaviour, BehaviourError, finite_score  # noqa: E402


class BehaviourReward(gym.Wrapper):  # type: ignore[type-arg]
    """Returns the behaviour's score as the reward; the env's own in ``info["env_reward"]``,
    the success measure's share in ``info["behaviour_progress"]``."""

    def __init__(self, env: gym.Env, behaviour: Behaviour) -> None:  # type: ignore[type-arg]
        super().__init__(env)
        self.behaviour = behaviour
        self._obs: np.ndarray = np.zeros(env.observation_space.shape or (), np.float64)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        before = self._obs
        obs, reward, terminated, truncated, info = self.env.step(action)
        _, data = model_and_data(self.env)
        b = self.behaviour
        try:
            score = finite_score(b, b.score(before, action, obs, data))
            progress = score if b.progress is None else b.progress(before, action, obs, data)
            progress = finite_score(b, progress)
        except BehaviourError:
            raise
        except Exception as err:  # a user's function: one sentence, not a deep traceback
            raise BehaviourError(
                f"behaviour {b.name!r} fails on a step ({type(err).__name__}: {err})."
            ) from None
        info = dict(info, env_reward=float(reward), behaviour_progress=progress)
        self._obs = obs
        return obs, score, terminated, truncated, info


def make_env(
    env_id: str,
    render_mode: str | None = None,
    behaviour: Behaviour | None = None,
    **kwargs: Any,
) -> gym.Env:
    """One env copy; with a ``behaviour``, its settings applied and its score as the reward
    (the env's own in ``info["env_reward"]``, see :mod:`gapref.behaviours`). A Control Suite
    id (``dm_control/walker-walk-v0``) gives its env with the observation flattened."""
    make = dmc.make if dmc.is_dmc(env_id) else gym.make
    if behaviour is None:
        return make(env_id, render_mode=render_mode, **kwargs)
    settings = dict(behaviour.env_settings) | kwargs
    if behaviour.episode_steps is not None:
        settings.setdefault("max_episode_steps", behaviour.episode_steps)
    return BehaviourReward(make(env_id, render_mode=render_mode, **settings), behaviour)


def make_vec_env(env_id: str, num_envs: int, behaviour: Behaviour | None = None) -> SyncVectorEnv:
    """``num_envs`` copies stepped in this process.

    Small MuJoCo envs step in tens of microseconds, so a subprocess per copy
    (``AsyncVectorEnv``) costs more in pickling than it saves on two cores. Resets happen in
    the same step as the termination, with the terminal observation in ``info["final_obs"]``.
    """
    return SyncVectorEnv(
        [lambda: make_env(env_id, behaviour=behaviour) for _ in range(num_envs)],
        autoreset_mode=AutoresetMode.SAME_STEP,
    )


def model_and_data(env: gym.Env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """MuJoCo's model and data of an env copy: a Gymnasium MuJoCo env's, or a Control Suite
    task's physics'."""
    found = dmc.model_and_data(env)
    if found is not None:
        return found
    return env.unwrapped.model, env.unwrapped.data  # type: ignore[attr-defined]


def sim_state(env: gym.Env) -> np.ndarray:
    """MuJoCo ``qpos`` then ``qvel`` of an env copy, ``[nq + nv]`` float64."""
    _, data = model_and_data(env)
    return np.concatenate([data.qpos, data.qvel])


def vec_sim_states(envs: SyncVectorEnv) -> np.ndarray:
    """``[num_envs, nq + nv]`` MuJoCo states of every copy."""
    return np.stack([sim_state(e) for e in envs.envs])


def set_sim_state(env: gym.Env, state: np.ndarray) -> None:
    """Put an env copy into a saved MuJoCo state (for re-rendering a segment)."""
    found = dmc.model_and_data(env)
    if found is None:
        nq = env.unwrapped.model.nq  # type: ignore[attr-defined]
        env.unwrapped.set_state(state[:nq], state[nq:])  # type: ignore[attr-defined]
        return
    model, data = found
    data.qpos[:] = state[: model.nq]
    data.qvel[:] = state[model.nq :]
    mujoco.mj_forward(model, data)
